//! Crash-safe run directories: a full disk keeps the previous checkpoint while training goes
//! on; a resume takes the newest checkpoint that verifies (checksums, and the checkpoint's own
//! records agreeing), falls back past damaged, missing or half-swapped ones, and refuses a
//! directory that shows a run happened but holds no loadable checkpoint.

use std::path::{Path, PathBuf};

use sacmrl_config::TrainConfig;
use sacmrl_train::checkpoint::{self, Manifest, Resume};
use sacmrl_train::driver::ProgressSink;
use sacmrl_train::{Progress, TrainError, train};

mod common;
use common::{serial, small_config};

/// The disk of `out` is full from update `from` to before update `to`.
struct FullDisk {
    out: PathBuf,
    from: u64,
    to: u64,
    failures: u64,
    /// (update, the update count of the checkpoint on disk then).
    seen: Vec<(u64, u64)>,
}

impl ProgressSink for FullDisk {
    fn on_update(&mut self, p: &Progress) {
        sacmrl_fs::inject_write_failure(&self.out, (self.from..self.to).contains(&p.update));
        let on_disk = checkpoint::verify(&self.out.join(checkpoint::CHECKPOINT))
            .map(|m| m.counters.updates)
            .unwrap_or(u64::MAX);
        self.seen.push((p.update, on_disk));
    }
    fn on_checkpoint_failed(&mut self, _error: &TrainError) {
        self.failures += 1;
    }
}

#[test]
fn a_full_disk_keeps_the_previous_checkpoint_and_training_goes_on() {
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let config = small_config(6, 1);
    let mut sink = FullDisk {
        out: out.clone(),
        from: 2,
        to: 4,
        failures: 0,
        seen: Vec::new(),
    };
    let outcome = train(&config, &out, None, &mut sink).unwrap();
    sacmrl_fs::inject_write_failure(&out, false);
    assert_eq!(outcome.final_progress.update, 6, "training went on");
    // Updates 2 and 3 could not be saved; update 1's checkpoint stayed in place and verified.
    assert_eq!(sink.failures, 2);
    let on_disk: Vec<u64> = sink.seen.iter().map(|(_, d)| *d).collect();
    assert_eq!(on_disk, vec![0, 1, 1, 1, 4, 5], "{:?}", sink.seen);
    let m = checkpoint::verify(&out.join(checkpoint::CHECKPOINT)).unwrap();
    assert_eq!((m.counters.updates, m.policy_version), (6, 6));
    let leftovers: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains("tmp"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let dst = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &dst);
        } else {
            std::fs::copy(e.path(), dst).unwrap();
        }
    }
}

/// The version a learner resumed from `out` has, or the error.
fn resumed(config: &TrainConfig, out: &Path) -> Result<(u64, Manifest), TrainError> {
    let r = checkpoint::restore(config, out, Resume::IfPresent)?;
    Ok((r.learner.policy_version(), r.manifest))
}

fn flip_byte(file: &Path) {
    let mut bytes = std::fs::read(file).unwrap();
    let i = bytes.len() / 2;
    bytes[i] ^= 0x55;
    std::fs::write(file, bytes).unwrap();
}

#[test]
fn resume_takes_the_newest_checkpoint_that_verifies() {
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let base = dir.path().join("base");
    let config = small_config(3, 1);
    train(&config, &base, None, &mut |_: &Progress| {}).unwrap();
    let case = |name: &str, damage: &dyn Fn(&Path)| -> Result<(u64, Manifest), TrainError> {
        let out = dir.path().join(name);
        copy_dir(&base, &out);
        damage(&out);
        resumed(&config, &out)
    };
    let ck = |out: &Path| out.join(checkpoint::CHECKPOINT);
    let old = |out: &Path| out.join(checkpoint::CHECKPOINT_OLD);

    // Intact: the newest.
    let (v, m) = case("intact", &|_| {}).unwrap();
    assert_eq!((v, m.counters.updates), (3, 3));
    // A flipped byte, a truncated file, a missing file in the newest: the one before.
    for (name, damage) in [
        (
            "flipped",
            &(|o: &Path| flip_byte(&ck(o).join(checkpoint::LEARNER_WEIGHTS))) as &dyn Fn(&Path),
        ),
        ("truncated", &|o: &Path| {
            std::fs::write(ck(o).join(checkpoint::POLICY), b"SACM").unwrap()
        }),
        ("missing-learner-ot", &|o: &Path| {
            std::fs::remove_file(ck(o).join(checkpoint::LEARNER_WEIGHTS)).unwrap()
        }),
        ("missing-checksums", &|o: &Path| {
            // Without checksums the records must still agree: remove learner.json too.
            std::fs::remove_file(ck(o).join(checkpoint::CHECKSUMS)).unwrap();
            std::fs::remove_file(ck(o).join(checkpoint::LEARNER_COUNTERS)).unwrap();
        }),
    ] {
        let (v, m) = case(name, damage).unwrap();
        assert_eq!((v, m.counters.updates), (2, 2), "{name}");
    }
    // An implausible policy version, with checksums rewritten to match: refused by the
    // checkpoint's own records, so the one before is taken.
    let (v, _) = case("implausible-version", &|o: &Path| {
        let file = ck(o).join(checkpoint::LEARNER_COUNTERS);
        let text = std::fs::read_to_string(&file).unwrap();
        let mut j: serde_json::Value = serde_json::from_str(&text).unwrap();
        j["policy_version"] = 999_999.into();
        std::fs::write(&file, j.to_string()).unwrap();
        let sums_file = ck(o).join(checkpoint::CHECKSUMS);
        let mut sums: checkpoint::Checksums =
            serde_json::from_str(&std::fs::read_to_string(&sums_file).unwrap()).unwrap();
        sums.files.insert(
            checkpoint::LEARNER_COUNTERS.into(),
            sacmrl_fs::sha256_file(&file).unwrap(),
        );
        std::fs::write(&sums_file, serde_json::to_string(&sums).unwrap()).unwrap();
        let err = checkpoint::verify(&ck(o)).unwrap_err().to_string();
        assert!(err.contains("999999"), "{err}");
    })
    .unwrap();
    assert_eq!(v, 2);
    // Killed inside the swap: `checkpoint/` already moved aside, the new one complete in its
    // temporary directory — the new one is taken; an incomplete temporary is not.
    let (v, _) = case("in-the-swap", &|o: &Path| {
        std::fs::rename(ck(o), o.join(".checkpoint.tmpAbC123")).unwrap();
    })
    .unwrap();
    assert_eq!(v, 3);
    let (v, _) = case("in-the-swap-incomplete", &|o: &Path| {
        let t = o.join(".checkpoint.tmpAbC123");
        std::fs::rename(ck(o), &t).unwrap();
        std::fs::remove_file(t.join(checkpoint::CHECKSUMS)).unwrap();
    })
    .unwrap();
    assert_eq!(v, 2);

    // Nothing loadable, in a directory that shows a run happened: an error, not version 0.
    for (name, damage) in [
        (
            "both-damaged",
            &(|o: &Path| {
                flip_byte(&ck(o).join(checkpoint::LEARNER_WEIGHTS));
                flip_byte(&old(o).join(checkpoint::POLICY));
            }) as &dyn Fn(&Path),
        ),
        ("no-checkpoint-but-training-csv", &|o: &Path| {
            std::fs::remove_dir_all(ck(o)).unwrap();
            std::fs::remove_dir_all(old(o)).unwrap();
        }),
        ("only-an-incomplete-temporary", &|o: &Path| {
            std::fs::remove_dir_all(old(o)).unwrap();
            let t = o.join("checkpoint.tmp");
            std::fs::rename(ck(o), &t).unwrap();
            std::fs::remove_file(t.join(checkpoint::LEARNER_WEIGHTS)).unwrap();
        }),
    ] {
        let err = match case(name, damage) {
            Ok((v, _)) => panic!("{name}: resumed at version {v}"),
            Err(e) => e.to_string(),
        };
        assert!(
            err.contains("no complete checkpoint") && err.contains("refusing to start again"),
            "{name}: {err}"
        );
    }
    // An empty directory starts fresh.
    let fresh = dir.path().join("fresh");
    std::fs::create_dir_all(&fresh).unwrap();
    assert_eq!(resumed(&config, &fresh).unwrap().0, 0);
}

#[test]
fn adding_the_scheduler_state_keeps_the_checkpoint_verified() {
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let config = small_config(2, 1);
    train(&config, &out, None, &mut |_: &Progress| {}).unwrap();
    let ck = out.join(checkpoint::CHECKPOINT);
    let state = checkpoint::read_scheduler_state(&ck).unwrap().unwrap();
    let mut changed = state.clone();
    changed.completed += 1000;
    checkpoint::write_scheduler_state(&ck, &changed).unwrap();
    let m = checkpoint::verify(&ck).unwrap();
    assert_eq!(m.counters.updates, 2);
    assert_eq!(
        checkpoint::read_scheduler_state(&ck)
            .unwrap()
            .unwrap()
            .completed,
        state.completed + 1000
    );
    // The version before the change is the fallback.
    let old = out.join(checkpoint::CHECKPOINT_OLD);
    assert_eq!(
        checkpoint::read_scheduler_state(&old)
            .unwrap()
            .unwrap()
            .completed,
        state.completed
    );
}
