//! Senders and receivers in other processes, some killed with SIGKILL.
//!
//! This test binary has no libtest harness (`harness = false`): its `main` is the parent, and
//! it re-executes itself with `SACMRL_SHM_CHILD` set to act as a child. Running the phases one
//! after another in a single thread keeps the count of cleaned-up dead nodes deterministic (a
//! node created concurrently would clean them up first).

mod common;

use std::collections::HashMap;
use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::{body_size, check_payload, make_payload, receive_n, test_config};
use sacmrl_shm::{
    PORT_MARGIN, ShmConfig, ShmError, TrajectoryReceiver, TrajectorySender, cleanup_dead_nodes,
};

const PATIENCE: Duration = Duration::from_secs(60);
const CHILD_MODE: &str = "SACMRL_SHM_CHILD";
const CHILD_RUN_ID: &str = "SACMRL_SHM_CHILD_RUN_ID";
const CHILD_SENDER: &str = "SACMRL_SHM_CHILD_SENDER";
const CHILD_COUNT: &str = "SACMRL_SHM_CHILD_COUNT";
const MAX_BODY_BYTES: usize = 50_000;

fn child_config(run_id: &str) -> ShmConfig {
    let mut cfg = ShmConfig::new(run_id, 1);
    cfg.trajectory_buffer = 4;
    cfg.initial_trajectory_bytes = 64 << 10;
    cfg
}

fn env(name: &str) -> String {
    std::env::var(name).unwrap_or_else(|_| panic!("{name} not set"))
}

/// Child: sends `count` payloads (0 = until killed), retrying each until it is delivered.
fn child_sender() {
    let cfg = child_config(&env(CHILD_RUN_ID));
    let sender: u32 = env(CHILD_SENDER).parse().unwrap();
    let count: u32 = env(CHILD_COUNT).parse().unwrap();
    let mut tx = TrajectorySender::open(&cfg, &format!("child-{sender}")).unwrap();
    let mut seq = 0;
    while count == 0 || seq < count {
        let payload = make_payload(sender, seq, body_size(sender, seq, MAX_BODY_BYTES));
        match tx.send(&payload, Duration::from_millis(100)) {
            Ok(true) => seq += 1,
            Ok(false) | Err(ShmError::Timeout { .. }) => {
                std::thread::sleep(Duration::from_millis(1));
            }
            Err(e) => panic!("child send failed: {e}"),
        }
    }
}

/// Child: opens the receiver, says so on stdout and waits to be killed.
fn child_receiver() {
    let cfg = child_config(&env(CHILD_RUN_ID));
    let _rx = TrajectoryReceiver::open(&cfg).unwrap();
    println!("ready");
    loop {
        std::thread::sleep(Duration::from_secs(1));
    }
}

fn spawn_child(mode: &str, run_id: &str, sender: u32, count: u32) -> Child {
    Command::new(std::env::current_exe().unwrap())
        .env(CHILD_MODE, mode)
        .env(CHILD_RUN_ID, run_id)
        .env(CHILD_SENDER, sender.to_string())
        .env(CHILD_COUNT, count.to_string())
        .stdout(Stdio::piped())
        .spawn()
        .expect("spawn child")
}

fn kill(mut child: Child) {
    child.kill().expect("SIGKILL child"); // std's kill is SIGKILL on Unix
    let status = child.wait().unwrap();
    assert!(!status.success(), "the child was killed, not finished");
}

/// Checks that the payloads of each sender continue its sequence without gaps or repeats.
fn check_sequences(next: &mut HashMap<u32, u32>, got: &[(u32, u32)]) {
    for &(sender, seq) in got {
        let expected = next.entry(sender).or_insert(0);
        assert_eq!(seq, *expected, "sender {sender} out of order or duplicated");
        *expected += 1;
    }
}

/// Drains what is queued now (payloads a killed child delivered before it died).
fn drain(rx: &mut TrajectoryReceiver) -> Vec<(u32, u32)> {
    let mut got = Vec::new();
    while let Some(id) = rx.try_recv(check_payload).unwrap() {
        got.push(id);
    }
    got
}

/// Child senders deliver to a parent receiver; killed senders are cleaned up and their slots
/// reused, more times than the service has publisher slots.
fn killed_senders_are_cleaned_up_and_replaced() {
    let cfg = child_config(&test_config("mp-senders", 1).run_id);
    let mut rx = TrajectoryReceiver::open(&cfg).unwrap();
    let mut next = HashMap::new();

    // A child that finishes normally: all of its payloads arrive intact, once, in order.
    let mut child = spawn_child("sender", &cfg.run_id, 0, 60);
    let got = receive_n(&mut rx, 60, PATIENCE);
    assert!(child.wait().unwrap().success());
    check_sequences(&mut next, &got);
    assert!(drain(&mut rx).is_empty());

    // max_workers = 1, so the service has 1 + PORT_MARGIN publisher slots: kill more senders
    // than that, each mid-run.
    for sender in 1..=(2 + PORT_MARGIN as u32) {
        let child = spawn_child("sender", &cfg.run_id, sender, 0);
        let got = receive_n(&mut rx, 8, PATIENCE);
        check_sequences(&mut next, &got);
        kill(child);
        let rest = drain(&mut rx);
        check_sequences(&mut next, &rest);
        let cleaned = cleanup_dead_nodes().unwrap();
        assert!(
            cleaned >= 1,
            "the killed sender {sender}'s node was not cleaned up"
        );
    }
    assert_eq!(cleanup_dead_nodes().unwrap(), 0, "nothing left to clean");

    // A fresh sender opens (in this process and in a new one) and is received.
    let mut tx = TrajectorySender::open(&cfg, "fresh").unwrap();
    assert!(tx.send(&make_payload(100, 0, 1000), PATIENCE).unwrap());
    let got = receive_n(&mut rx, 1, PATIENCE);
    check_sequences(&mut next, &got);
    let mut child = spawn_child("sender", &cfg.run_id, 101, 10);
    let got = receive_n(&mut rx, 10, PATIENCE);
    assert!(child.wait().unwrap().success());
    check_sequences(&mut next, &got);
    assert_eq!(next[&101], 10);
}

/// A receiver (learner) killed with SIGKILL is replaced by a new one that the same live sender
/// reaches; the receiver's single slot is freed by the cleanup.
fn killed_receiver_is_replaced() {
    let cfg = child_config(&test_config("mp-receiver", 1).run_id);
    let mut tx = TrajectorySender::open(&cfg, "w0").unwrap();
    let mut child = spawn_child("receiver", &cfg.run_id, 0, 0);
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    assert_eq!(line.trim(), "ready");
    assert_eq!(tx.receivers(), 1);
    // Deliver into the child's queue, then kill it with the payload unread.
    assert!(tx.send(&make_payload(0, 0, 10), PATIENCE).unwrap());
    kill(child);

    assert!(
        cleanup_dead_nodes().unwrap() >= 1,
        "the killed receiver was not cleaned up"
    );
    assert_eq!(tx.receivers(), 0);
    let mut rx = TrajectoryReceiver::open(&cfg).unwrap();
    let deadline = Instant::now() + PATIENCE;
    while !tx.send(&make_payload(0, 1, 10), PATIENCE).unwrap() {
        assert!(
            Instant::now() < deadline,
            "the new receiver is never reached"
        );
    }
    assert_eq!(receive_n(&mut rx, 1, PATIENCE), vec![(0, 1)]);
}

fn main() {
    match std::env::var(CHILD_MODE).as_deref() {
        Ok("sender") => return child_sender(),
        Ok("receiver") => return child_receiver(),
        Ok(other) => panic!("unknown child mode {other:?}"),
        Err(_) => {}
    }
    let tests: [(&str, fn()); 2] = [
        (
            "killed_senders_are_cleaned_up_and_replaced",
            killed_senders_are_cleaned_up_and_replaced,
        ),
        ("killed_receiver_is_replaced", killed_receiver_is_replaced),
    ];
    for (name, test) in tests {
        print!("test {name} ... ");
        test();
        println!("ok");
    }
}
