//! The transport within one process: senders and subscribers on threads, reconnection,
//! backpressure, policy history and config checks.

mod common;

use std::collections::HashMap;
use std::time::{Duration, Instant};

use common::{body_size, check_payload, make_payload, receive_n, test_config};
use sacmrl_shm::{
    PORT_MARGIN, PolicyPublisher, PolicySubscriber, ShmConfig, ShmError, TrajectoryReceiver,
    TrajectorySender,
};

const PATIENCE: Duration = Duration::from_secs(60);
const SHORT: Duration = Duration::from_millis(20);

/// Sends until delivered, retrying on timeouts; panics if no receiver is connected.
fn send_delivered(tx: &mut TrajectorySender, payload: &[u8]) {
    loop {
        match tx.send(payload, Duration::from_secs(1)) {
            Ok(true) => return,
            Ok(false) => panic!("no receiver connected"),
            Err(ShmError::Timeout { .. }) => continue,
            Err(e) => panic!("send failed: {e}"),
        }
    }
}

/// Polls the policy subscriber until it has a snapshot (hang guard, not a speed check).
fn latest_eventually(sub: &mut PolicySubscriber) -> Vec<u8> {
    let deadline = Instant::now() + PATIENCE;
    loop {
        if let Some(snapshot) = sub.try_latest().expect("try_latest") {
            return snapshot;
        }
        assert!(Instant::now() < deadline, "no policy snapshot arrived");
        std::thread::sleep(Duration::from_millis(1));
    }
}

#[test]
fn role_objects_can_move_between_threads() {
    fn send_sync<T: Send + Sync>() {}
    send_sync::<TrajectorySender>();
    send_sync::<TrajectoryReceiver>();
    send_sync::<PolicyPublisher>();
    send_sync::<PolicySubscriber>();
}

#[test]
fn many_senders_one_receiver_exactly_once_in_order() {
    const SENDERS: u32 = 4;
    const PER_SENDER: u32 = 150;
    let cfg = test_config("many", SENDERS as usize);
    let mut rx = TrajectoryReceiver::open(&cfg).unwrap();

    let handles: Vec<_> = (0..SENDERS)
        .map(|s| {
            let cfg = cfg.clone();
            std::thread::spawn(move || {
                let mut tx = TrajectorySender::open(&cfg, &format!("w{s}")).unwrap();
                for seq in 0..PER_SENDER {
                    send_delivered(&mut tx, &make_payload(s, seq, body_size(s, seq, 200_000)));
                }
            })
        })
        .collect();

    let got = receive_n(&mut rx, (SENDERS * PER_SENDER) as usize, PATIENCE);
    for h in handles {
        h.join().unwrap();
    }
    let mut next: HashMap<u32, u32> = HashMap::new();
    for (sender, seq) in got {
        let expected = next.entry(sender).or_insert(0);
        assert_eq!(seq, *expected, "sender {sender} out of order or duplicated");
        *expected += 1;
    }
    assert_eq!(next.len(), SENDERS as usize);
    assert!(next.values().all(|&n| n == PER_SENDER), "{next:?}");
    assert!(
        rx.try_recv(|_| ()).unwrap().is_none(),
        "an extra payload arrived"
    );
}

#[test]
fn receiver_opened_after_sender_gets_later_payloads() {
    let cfg = test_config("late-rx", 1);
    let mut tx = TrajectorySender::open(&cfg, "w0").unwrap();
    assert_eq!(tx.receivers(), 0);
    assert!(
        !tx.send(&make_payload(0, 0, 100), SHORT).unwrap(),
        "delivered to nobody"
    );

    let mut rx = TrajectoryReceiver::open(&cfg).unwrap();
    assert_eq!(tx.receivers(), 1);
    assert!(tx.send(&make_payload(0, 1, 100), SHORT).unwrap());
    assert!(tx.send(&make_payload(0, 2, 100), SHORT).unwrap());
    assert_eq!(receive_n(&mut rx, 2, PATIENCE), vec![(0, 1), (0, 2)]);
    assert!(rx.try_recv(|_| ()).unwrap().is_none());
}

#[test]
fn restarted_receiver_is_reached_by_the_same_sender() {
    let cfg = test_config("restart-rx", 2);
    let mut tx = TrajectorySender::open(&cfg, "w0").unwrap();
    let mut rx = TrajectoryReceiver::open(&cfg).unwrap();
    assert!(tx.send(&make_payload(0, 0, 10), SHORT).unwrap());
    assert_eq!(receive_n(&mut rx, 1, PATIENCE), vec![(0, 0)]);

    drop(rx);
    assert_eq!(tx.receivers(), 0);
    assert!(!tx.send(&make_payload(0, 1, 10), SHORT).unwrap());

    let mut rx = TrajectoryReceiver::open(&cfg).unwrap();
    assert!(tx.send(&make_payload(0, 2, 10), SHORT).unwrap());
    // A sender that opens after the restart reaches it too.
    let mut tx2 = TrajectorySender::open(&cfg, "w1").unwrap();
    assert!(tx2.send(&make_payload(1, 0, 10), SHORT).unwrap());
    let mut got = receive_n(&mut rx, 2, PATIENCE);
    got.sort_unstable();
    assert_eq!(got, vec![(0, 2), (1, 0)]);
}

#[test]
fn second_receiver_is_refused() {
    let cfg = test_config("two-rx", 1);
    let _rx = TrajectoryReceiver::open(&cfg).unwrap();
    let err = TrajectoryReceiver::open(&cfg).unwrap_err();
    assert!(
        matches!(
            err,
            ShmError::NoFreeSlot {
                port: "subscriber",
                ..
            }
        ),
        "{err}"
    );
}

#[test]
fn publisher_slots_cover_max_workers_plus_margin() {
    let cfg = test_config("slots", 3);
    let senders: Vec<_> = (0..3 + PORT_MARGIN)
        .map(|i| TrajectorySender::open(&cfg, &format!("w{i}")).unwrap())
        .collect();
    let err = TrajectorySender::open(&cfg, "one-too-many").unwrap_err();
    assert!(
        matches!(
            err,
            ShmError::NoFreeSlot {
                port: "publisher",
                ..
            }
        ),
        "{err}"
    );
    assert!(
        err.to_string().contains(&cfg.trajectory_service_name()),
        "{err}"
    );
    // A closed sender frees its slot.
    drop(senders);
    TrajectorySender::open(&cfg, "after").unwrap();
}

#[test]
fn full_buffer_times_out_instead_of_dropping() {
    let mut cfg = test_config("backpressure", 1);
    cfg.trajectory_buffer = 2;
    let mut rx = TrajectoryReceiver::open(&cfg).unwrap();
    let mut tx = TrajectorySender::open(&cfg, "w0").unwrap();
    assert!(tx.send(&make_payload(0, 0, 1000), SHORT).unwrap());
    assert!(tx.send(&make_payload(0, 1, 1000), SHORT).unwrap());
    // The buffer is full: every attempt times out, none drops or overwrites anything, and the
    // failed attempts do not leak shared memory.
    for _ in 0..5 {
        let err = tx.send(&make_payload(0, 2, 1000), SHORT).unwrap_err();
        assert!(
            matches!(err, ShmError::Timeout { timeout_ms: 20, .. }),
            "{err}"
        );
    }
    let err = tx
        .send(&make_payload(0, 2, 1000), Duration::ZERO)
        .unwrap_err();
    assert!(matches!(err, ShmError::Timeout { .. }), "{err}");

    assert_eq!(rx.try_recv(check_payload).unwrap(), Some((0, 0)));
    assert!(tx.send(&make_payload(0, 2, 1000), SHORT).unwrap());
    assert_eq!(receive_n(&mut rx, 2, PATIENCE), vec![(0, 1), (0, 2)]);
    assert!(
        rx.try_recv(|_| ()).unwrap().is_none(),
        "nothing more was queued"
    );
}

#[test]
fn blocked_sender_delivers_once_the_receiver_reads() {
    let mut cfg = test_config("blocked", 1);
    cfg.trajectory_buffer = 2;
    let mut rx = TrajectoryReceiver::open(&cfg).unwrap();
    let mut tx = TrajectorySender::open(&cfg, "w0").unwrap();
    let sender = std::thread::spawn(move || {
        (0..6)
            .map(|seq| tx.send(&make_payload(0, seq, 5000), PATIENCE).unwrap())
            .collect::<Vec<bool>>()
    });
    let got = receive_n(&mut rx, 6, PATIENCE);
    assert_eq!(sender.join().unwrap(), vec![true; 6]);
    assert_eq!(got, (0..6).map(|seq| (0, seq)).collect::<Vec<_>>());
}

#[test]
fn payloads_may_outgrow_their_initial_size() {
    let mut cfg = test_config("grow", 1);
    cfg.initial_trajectory_bytes = 1024;
    cfg.initial_policy_bytes = 1024;
    let mut rx = TrajectoryReceiver::open(&cfg).unwrap();
    let mut tx = TrajectorySender::open(&cfg, "w0").unwrap();
    let sizes = [0_usize, 10, 5000, 300_000, 1_500_000, 20];
    for (seq, &size) in sizes.iter().enumerate() {
        send_delivered(&mut tx, &make_payload(0, seq as u32, size));
        assert_eq!(rx.try_recv(check_payload).unwrap(), Some((0, seq as u32)));
    }
    assert!(
        tx.send(&[], SHORT).unwrap(),
        "an empty payload is delivered"
    );
    assert_eq!(rx.try_recv(<[u8]>::len).unwrap(), Some(0));

    let mut publisher = PolicyPublisher::open(&cfg).unwrap();
    let mut sub = PolicySubscriber::open(&cfg).unwrap();
    let big = make_payload(9, 9, 700_000);
    publisher.publish(&big).unwrap();
    assert_eq!(latest_eventually(&mut sub), big);
}

#[test]
fn late_policy_subscriber_gets_the_newest_snapshot() {
    let cfg = test_config("policy-late", 2);
    let mut publisher = PolicyPublisher::open(&cfg).unwrap();
    for v in 1..=3 {
        publisher.publish(&make_payload(0, v, 4000)).unwrap();
    }
    let mut sub = PolicySubscriber::open(&cfg).unwrap();
    assert_eq!(check_payload(&latest_eventually(&mut sub)), (0, 3));
    assert_eq!(
        sub.try_latest().unwrap(),
        None,
        "nothing new since the last call"
    );

    // Several publishes between two polls: only the newest is returned.
    for v in 4..=6 {
        publisher.publish(&make_payload(0, v, 4000)).unwrap();
    }
    assert_eq!(check_payload(&sub.try_latest().unwrap().unwrap()), (0, 6));
    assert_eq!(sub.try_latest().unwrap(), None);

    // A second subscriber opened now also starts from the newest.
    let mut sub2 = PolicySubscriber::open(&cfg).unwrap();
    assert_eq!(check_payload(&latest_eventually(&mut sub2)), (0, 6));
}

#[test]
fn subscriber_opened_before_any_publisher_gets_snapshots() {
    let cfg = test_config("policy-early", 1);
    let mut sub = PolicySubscriber::open(&cfg).unwrap();
    assert_eq!(sub.try_latest().unwrap(), None);
    let mut publisher = PolicyPublisher::open(&cfg).unwrap();
    publisher.publish(&make_payload(0, 1, 10)).unwrap();
    assert_eq!(check_payload(&latest_eventually(&mut sub)), (0, 1));
}

#[test]
fn restarted_policy_publisher_reaches_the_same_subscriber() {
    let cfg = test_config("policy-restart", 1);
    let mut sub = PolicySubscriber::open(&cfg).unwrap();
    let mut publisher = PolicyPublisher::open(&cfg).unwrap();
    publisher.publish(&make_payload(0, 1, 10)).unwrap();
    assert_eq!(check_payload(&latest_eventually(&mut sub)), (0, 1));

    drop(publisher);
    let mut publisher = PolicyPublisher::open(&cfg).unwrap();
    publisher.publish(&make_payload(1, 2, 10)).unwrap();
    assert_eq!(check_payload(&latest_eventually(&mut sub)), (1, 2));
}

#[test]
fn invalid_configs_are_refused_with_the_field_and_value() {
    let mut cfg = test_config("invalid", 1);
    cfg.max_workers = 0;
    let err = TrajectorySender::open(&cfg, "w0").unwrap_err();
    assert!(matches!(
        err,
        ShmError::InvalidConfig {
            field: "max_workers",
            ..
        }
    ));
    assert!(err.to_string().contains("max_workers = 0"), "{err}");

    let mut cfg = test_config("invalid", 1);
    cfg.trajectory_buffer = 0;
    assert!(matches!(
        TrajectoryReceiver::open(&cfg).unwrap_err(),
        ShmError::InvalidConfig {
            field: "trajectory_buffer",
            ..
        }
    ));

    let cfg = ShmConfig::new("a/b", 1);
    let err = PolicyPublisher::open(&cfg).unwrap_err();
    assert!(err.to_string().contains("\"a/b\""), "{err}");
    assert!(matches!(
        PolicySubscriber::open(&ShmConfig::new("", 1)).unwrap_err(),
        ShmError::InvalidConfig {
            field: "run_id",
            ..
        }
    ));
}

#[test]
fn defaults_and_service_names() {
    let cfg = ShmConfig::new("run7", 3);
    assert_eq!(cfg.trajectory_buffer, 16);
    assert_eq!(cfg.initial_trajectory_bytes, 4 * 1024 * 1024);
    assert_eq!(cfg.initial_policy_bytes, 2 * 1024 * 1024);
    assert_eq!(cfg.trajectory_service_name(), "sacmrl/run7/trajectories");
    assert_eq!(cfg.policy_service_name(), "sacmrl/run7/policy");
    cfg.validate().unwrap();
}
