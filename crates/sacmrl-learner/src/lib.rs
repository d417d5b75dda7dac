//! The learner: the SACMRL policy network in tch (libtorch), its losses and its updates.
//!
//! tch lives in this crate only: rollout workers run the exported weights through
//! `sacmrl-infer` (pure Rust) and never link libtorch.

pub mod learner;
pub mod model;
pub mod objectives;

#[cfg(test)]
mod tests {
    #[test]
    fn libtorch_links_and_runs() {
        let t = tch::Tensor::from_slice(&[1.0f32, 2.0, 3.0]);
        let s: f64 = t.sum(tch::Kind::Float).double_value(&[]);
        assert_eq!(s, 6.0);
    }
}
