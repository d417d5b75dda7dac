//! Training on one machine (being written).
