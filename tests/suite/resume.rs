//! Checkpoint and resume (issue #16, item 1), with real processes: a run killed with SIGKILL
//! after a checkpoint, and one stopped with SIGINT, are resumed with `shearlab resume`; the
//! final state, every saved state, `timeseries.csv`, `experiment.csv`, `grains.csv` and
//! `summary.json` (less its wall times) must equal the uninterrupted run's byte for byte.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn out_dir(name: &str) -> PathBuf {
    let d = root().join("target").join("test-out").join(name);
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// The fixture: 200 grains through a relaxation and a load to 5 % strain (an experiment with a
/// reference state at the load start, step 71), ~14 400 steps, ~1 s in release.
const SCENE: &str = "tests/scenes/cylinder_200_load.ron";

/// Checkpoints every this many steps (the first at step 0).
const EVERY: u64 = 4000;

fn shearlab() -> Command {
    use std::os::unix::process::CommandExt;
    let mut c = Command::new(env!("CARGO_BIN_EXE_shearlab"));
    c.current_dir(root()).stdout(Stdio::null()).stderr(Stdio::piped());
    // As from a terminal: a test harness started in the background would hand the child an
    // ignored SIGINT, which shearlab (rightly) leaves ignored.
    // SAFETY: signal(2) is async-signal-safe, as pre_exec requires.
    unsafe {
        c.pre_exec(|| {
            libc::signal(libc::SIGINT, libc::SIG_DFL);
            Ok(())
        });
    }
    c
}

/// `run` of the fixture into `out`, saving every 4th row's state and checkpointing every
/// [`EVERY`] steps.
fn run_command(out: &Path) -> Command {
    let mut c = shearlab();
    c.args(["run", SCENE, "--quiet", "--save-states", "4", "--checkpoint-every", &format!("{EVERY}steps"), "--out"]).arg(out);
    c
}

/// The step of the checkpoint in `out`, if one is there.
fn checkpoint_step(out: &Path) -> Option<u64> {
    let text = std::fs::read(out.join("checkpoint.json")).ok()?;
    let v: serde_json::Value = serde_json::from_slice(&text).expect("a checkpoint is whole whenever it is there");
    v["state"]["step"].as_u64()
}

/// Starts the run, waits for its second checkpoint (at the first row after step [`EVERY`], in
/// the loading stage, with ~70 % of the run to go), then sends `signal` and waits for the
/// process; returns its exit status. Panics if the run ended before it could be signalled.
fn interrupt_after_second_checkpoint(out: &Path, signal: &str) -> std::process::ExitStatus {
    let mut child = run_command(out).spawn().unwrap();
    let start = Instant::now();
    while checkpoint_step(out).is_none_or(|s| s < EVERY) {
        if let Some(status) = child.try_wait().unwrap() {
            panic!("the run ended ({status}) before its second checkpoint");
        }
        assert!(start.elapsed() < Duration::from_secs(300), "no second checkpoint after 300 s");
        std::thread::sleep(Duration::from_millis(2));
    }
    let killed = Command::new("kill").args([signal, &child.id().to_string()]).status().unwrap();
    assert!(killed.success(), "kill {signal} failed");
    let status = child.wait().unwrap();
    assert!(!out.join("summary.json").exists() || signal != "-KILL", "a summary after SIGKILL: the run had ended before the kill");
    if let Ok(text) = std::fs::read_to_string(out.join("summary.json")) {
        assert!(!text.contains("\"completed\""), "the run completed before the {signal}");
    }
    status
}

fn resume(out: &Path) {
    let r = shearlab().arg("resume").arg(out).arg("--quiet").output().unwrap();
    assert!(r.status.success(), "resume failed: {}", String::from_utf8_lossy(&r.stderr));
}

/// The summary less what depends on the wall clock.
fn summary_less_wall(dir: &Path) -> serde_json::Value {
    let mut v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    let o = v.as_object_mut().unwrap();
    o.remove("wall_seconds");
    o.remove("particle_steps_per_second");
    v
}

fn states(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> =
        std::fs::read_dir(dir.join("states")).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
    v.sort();
    v
}

fn assert_same_run(straight: &Path, resumed: &Path, what: &str) {
    assert_eq!(summary_less_wall(straight), summary_less_wall(resumed), "{what}: summary.json differs");
    assert_eq!(summary_less_wall(resumed)["status"], "completed");
    for f in ["timeseries.csv", "experiment.csv", "grains.csv"] {
        let a = std::fs::read(straight.join(f)).unwrap();
        assert!(a.len() > 200, "{f} is nearly empty");
        assert!(a == std::fs::read(resumed.join(f)).unwrap(), "{what}: {f} differs from the uninterrupted run's");
    }
    let names = states(straight);
    assert!(names.len() > 10, "only {} saved states", names.len());
    assert_eq!(names, states(resumed), "{what}: the saved states differ in their steps");
    for n in &names {
        let a = std::fs::read(straight.join("states").join(n)).unwrap();
        assert!(a == std::fs::read(resumed.join("states").join(n)).unwrap(), "{what}: states/{n} differs");
    }
    assert!(!resumed.join("checkpoint.json").exists(), "{what}: a completed run keeps its checkpoint");
    let left: Vec<String> = std::fs::read_dir(resumed)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .filter(|n| n.ends_with(".partial") || n.ends_with(".tmp"))
        .collect();
    assert!(left.is_empty(), "{what}: left {left:?}");
}

#[test]
fn a_killed_and_an_interrupted_run_resume_to_the_uninterrupted_run_byte_for_byte() {
    let straight = out_dir("resume-straight");
    let r = run_command(&straight).output().unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    assert!(!straight.join("checkpoint.json").exists(), "a completed run keeps its checkpoint");

    // SIGKILL: nothing is written after the kill; the checkpoint and the streams' first bytes are
    // all there is. The rows and states written after the checkpoint are cut and written again.
    let killed = out_dir("resume-killed");
    let status = interrupt_after_second_checkpoint(&killed, "-KILL");
    assert!(!status.success());
    assert!(killed.join("timeseries.csv.partial").exists(), "the killed run's stream is not partial");
    resume(&killed);
    assert_same_run(&straight, &killed, "SIGKILL");

    // SIGINT: the run writes a checkpoint at the step it reached, renames its outputs, says
    // how to resume in its summary and exits non-zero.
    let stopped = out_dir("resume-sigint");
    let status = interrupt_after_second_checkpoint(&stopped, "-INT");
    assert!(!status.success(), "an interrupted run exits with success");
    let s: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(stopped.join("summary.json")).unwrap()).unwrap();
    assert_eq!(s["status"], "interrupted", "{s}");
    assert!(s["error"].as_str().unwrap().contains("shearlab resume"), "{s}");
    assert!(stopped.join("timeseries.csv").exists() && !stopped.join("timeseries.csv.partial").exists());
    let cp: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(stopped.join("checkpoint.json")).unwrap()).unwrap();
    assert_eq!(cp["reason"], "interrupt");
    assert!(cp["state"]["step"].as_u64().unwrap() >= EVERY);
    // A second run into the folder is refused with the way to resume it.
    let again = run_command(&stopped).output().unwrap();
    assert!(!again.status.success() && String::from_utf8_lossy(&again.stderr).contains("shearlab resume"));
    resume(&stopped);
    assert_same_run(&straight, &stopped, "SIGINT");

    // A completed run has nothing to resume.
    let r = shearlab().arg("resume").arg(&stopped).output().unwrap();
    assert!(!r.status.success() && String::from_utf8_lossy(&r.stderr).contains("checkpoint"), "{}", String::from_utf8_lossy(&r.stderr));
}

#[test]
fn an_interrupt_just_after_a_checkpoint_ends_the_run_on_that_checkpoint() {
    // The interrupt is seen before the first step of the tick after a periodic checkpoint: the
    // state is the checkpoint's, so no new one is written, and the run must still end (it
    // waited for a checkpoint that never came, for ever, before the fix). Then it resumes to
    // its end.
    use shearlab::app::runner::{Checkpointing, DemControl, DemStatus, checkpoint_every, finish_plugins, headless_app};
    use shearlab::io::checkpoint::CheckpointEvery;
    let scene = shearlab::io::scene::Scene::load(&root().join("tests/scenes/cylinder_200.ron")).unwrap();
    let out = out_dir("resume-interrupt-at-checkpoint");
    let mut app = headless_app(&scene, &out, 1, false).unwrap();
    checkpoint_every(&mut app, Some(CheckpointEvery::Steps(200)));
    let flag: &'static std::sync::atomic::AtomicBool = Box::leak(Box::new(std::sync::atomic::AtomicBool::new(false)));
    app.world_mut().resource_mut::<DemControl>().interrupt = Some(flag);
    finish_plugins(&mut app);
    while app.world().resource::<Checkpointing>().written < 2 {
        assert!(!app.world().resource::<DemStatus>().finished, "the run ended before its second checkpoint");
        app.update();
    }
    let at = app.world().resource::<DemStatus>().step;
    flag.store(true, std::sync::atomic::Ordering::SeqCst);
    for _ in 0..10 {
        app.update();
    }
    let status = app.world().resource::<DemStatus>();
    assert!(status.finished, "the interrupted run did not end within 10 ticks");
    assert_eq!(status.step, at, "the run stepped after the interrupt");
    assert_eq!(status.summary.as_ref().unwrap().status, "interrupted");
    assert_eq!(app.world().resource::<Checkpointing>().written, 2, "a second checkpoint of the same step");
    let (app, _) = shearlab::app::runner::resume_app(&out, None, false).unwrap();
    let s = shearlab::app::runner::run_to_end(app, &out).unwrap();
    assert_eq!(s.status, "completed", "{:?}", s.error);
}
