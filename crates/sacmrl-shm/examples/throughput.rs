//! Ad-hoc throughput of the trajectory service: one sender thread, one receiver thread,
//! fixed-size payloads. `cargo run --release -p sacmrl-shm --example throughput -- [MB] [COUNT]`
//!
//! The receiver reads every byte of each payload (a sum), as a decoder would.

use std::time::{Duration, Instant};

use sacmrl_shm::{ShmConfig, ShmError, TrajectoryReceiver, TrajectorySender};

fn main() -> Result<(), ShmError> {
    let mut args = std::env::args().skip(1);
    let payload_mb: f64 = args.next().map_or(1.0, |a| a.parse().expect("payload MB"));
    let count: usize = args.next().map_or(2000, |a| a.parse().expect("count"));
    let payload_bytes = (payload_mb * 1e6) as usize;

    let cfg = ShmConfig::new(&format!("throughput-{}", std::process::id()), 1);
    let mut rx = TrajectoryReceiver::open(&cfg)?;
    let mut tx = TrajectorySender::open(&cfg, "bench")?;
    let payload: Vec<u8> = (0..payload_bytes).map(|i| (i % 251) as u8).collect();

    let start = Instant::now();
    let sender = std::thread::spawn(move || -> Result<(), ShmError> {
        let mut sent = 0;
        while sent < count {
            match tx.send(&payload, Duration::from_secs(1)) {
                Ok(true) => sent += 1,
                Ok(false) => panic!("receiver vanished"),
                Err(ShmError::Timeout { .. }) => {}
                Err(e) => return Err(e),
            }
        }
        Ok(())
    });
    let mut received = 0;
    let mut checksum = 0_u64;
    while received < count {
        let sum = rx.try_recv(|bytes| {
            bytes
                .chunks(8)
                .map(|c| c.iter().fold(0_u64, |a, &b| a << 8 | u64::from(b)))
                .fold(0_u64, u64::wrapping_add)
        })?;
        match sum {
            Some(s) => {
                checksum = checksum.wrapping_add(s);
                received += 1;
            }
            None => std::hint::spin_loop(),
        }
    }
    sender.join().expect("sender thread")?;
    let secs = start.elapsed().as_secs_f64();
    println!(
        "{count} payloads of {payload_bytes} bytes in {secs:.3} s: {:.0} payloads/s, {:.0} MB/s (checksum {checksum:x})",
        count as f64 / secs,
        (count * payload_bytes) as f64 / 1e6 / secs,
    );
    Ok(())
}
