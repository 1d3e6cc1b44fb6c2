//! The headless runner and the scene format, end to end: every shipped scene runs, runs are
//! bitwise reproducible (also across thread counts), bad scenes are refused with their
//! location, a failed run keeps its outputs, and the ECS app obeys play/pause/step.

use std::path::{Path, PathBuf};

use shearlab::app::runner::{DemControl, DemStatus, headless_app, run_scene};
use shearlab::io::run_files::RunSummary;
use shearlab::io::scene::Scene;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// A fresh output directory under the target dir (removed first).
fn out_dir(name: &str) -> PathBuf {
    let d = root().join("target").join("test-out").join(name);
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn scene_files(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> =
        std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().path()).filter(|p| p.extension().is_some_and(|e| e == "ron")).collect();
    v.sort();
    v
}

#[test]
fn every_scene_in_scenes_runs() {
    let files = scene_files(&root().join("scenes"));
    assert!(files.len() >= 5, "scenes/ has {} files", files.len());
    for f in files {
        let scene = Scene::load(&f).unwrap_or_else(|e| panic!("{e}"));
        if scene.file.specimen.is_some() {
            // Experiment scenes take minutes (release) to hours (debug) at full size: here
            // they must parse and pass every cross-field check; the reduced variants run in
            // `experiments`.
            assert!(!scene.file.stages.is_empty(), "{}: a specimen without stages", f.display());
            continue;
        }
        let out = out_dir(&format!("scene-{}", f.file_stem().unwrap().to_string_lossy()));
        let s = run_scene(&scene, &out, 1, false).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
        assert_eq!(s.status, "completed", "{}: {:?}", f.display(), s.error);
        // Every listed output exists, the summary reads back, the time series has one row per
        // output interval plus the initial one.
        for o in &s.outputs {
            assert!(out.join(o).is_file(), "{}: {o} missing", f.display());
        }
        let back: RunSummary = serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
        assert_eq!(back, s);
        let rows = std::fs::read_to_string(out.join("timeseries.csv")).unwrap().lines().count() - 1;
        let expected = (scene.duration() / scene.output_interval()).round() as usize + 1;
        assert!(rows.abs_diff(expected) <= 1, "{}: {rows} rows, expected {expected}", f.display());
        assert!(!out.read_dir().unwrap().any(|e| e.unwrap().path().to_string_lossy().contains(".partial")), "partial files left");
    }
}

fn read(dir: &Path, name: &str) -> Vec<u8> {
    std::fs::read(dir.join(name)).unwrap_or_else(|e| panic!("{}: {e}", dir.join(name).display()))
}

#[test]
fn same_scene_twice_gives_identical_files_on_any_thread_count() {
    // The tangential demonstration (history, sliding) and the dense box (1000 grains, walls,
    // neighbour rebuilds, damping): traces and time series must match byte for byte.
    for (name, file) in [("tangential", "fig4_5_tangential.ron"), ("dense", "dense_box.ron")] {
        let scene = Scene::load(&root().join("scenes").join(file)).unwrap();
        let runs: Vec<PathBuf> = [(1, "a"), (1, "b"), (2, "c")]
            .iter()
            .map(|(threads, tag)| {
                let out = out_dir(&format!("det-{name}-{tag}"));
                run_scene(&scene, &out, *threads, false).unwrap();
                out
            })
            .collect();
        for f in ["timeseries.csv", "contacts.csv", "trace.csv"] {
            if !runs[0].join(f).exists() {
                continue;
            }
            let a = read(&runs[0], f);
            assert!(a.len() > 100, "{name}/{f} is nearly empty");
            assert!(a == read(&runs[1], f), "{name}/{f}: two identical runs differ");
            assert!(a == read(&runs[2], f), "{name}/{f}: one thread and two threads differ");
        }
    }
}

#[test]
fn bad_scenes_are_refused_with_file_line_field_and_value() {
    // Each fixture's first line: `// expect: a | b | ...`, substrings the error must contain.
    let files = scene_files(&root().join("tests/bad_scenes"));
    assert!(files.len() >= 8);
    for f in files {
        let text = std::fs::read_to_string(&f).unwrap();
        let expect =
            text.lines().next().and_then(|l| l.strip_prefix("// expect: ")).unwrap_or_else(|| panic!("{}: no expectation", f.display()));
        let err = match Scene::load(&f) {
            Err(e) => e.to_string(),
            Ok(scene) => match scene.build(1) {
                Err(e) => e.to_string(),
                Ok(_) => panic!("{} was accepted", f.display()),
            },
        };
        for part in expect.split(" | ") {
            assert!(err.contains(part.trim()), "{}: error\n  {err}\nlacks\n  {part}", f.display());
        }
    }
}

#[test]
fn failed_run_keeps_its_outputs_and_says_why() {
    let scene = Scene::load(&root().join("tests/fixtures/unstable.ron")).unwrap();
    let out = out_dir("unstable");
    let s = run_scene(&scene, &out, 1, false).unwrap();
    assert_eq!(s.status, "failed");
    let err = s.error.clone().unwrap();
    assert!(err.contains("energy grows without a source") && err.contains("particle 1"), "{err}");
    assert!(s.steps < 1000, "the guard took {} steps", s.steps);
    // Every row up to the failing step is there, the last one at that step.
    let series = std::fs::read_to_string(out.join("timeseries.csv")).unwrap();
    assert_eq!(series.lines().count() - 1, s.steps as usize + 1);
    assert!(series.lines().last().unwrap().split(',').nth(1) == Some(&s.steps.to_string()));
    assert!(out.join("trace.csv").is_file());
    let back: RunSummary = serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(back.status, "failed");
}

#[test]
fn app_plays_pauses_and_single_steps() {
    let scene = Scene::load(&root().join("scenes/fig4_5_normal.ron")).unwrap();
    let out = out_dir("app-control");
    let mut app = headless_app(&scene, &out, 1, false).unwrap();
    shearlab::app::runner::finish_plugins(&mut app);
    let step = |app: &bevy::app::App| app.world().resource::<DemStatus>().step;
    // Play: ticks advance the clock until the next output (0.01 ms = 100 steps).
    for _ in 0..5 {
        app.update();
    }
    let played = step(&app);
    assert!(played >= 100 && played % 100 == 0, "played to step {played}");
    // Pause: nothing moves.
    app.world_mut().resource_mut::<DemControl>().paused = true;
    for _ in 0..3 {
        app.update();
    }
    assert_eq!(step(&app), played);
    // Single steps: exactly the number asked for.
    app.world_mut().resource_mut::<DemControl>().single_steps = 7;
    for _ in 0..3 {
        app.update();
    }
    assert_eq!(step(&app), played + 7);
    // Resume and finish.
    app.world_mut().resource_mut::<DemControl>().paused = false;
    for _ in 0..10_000 {
        app.update();
        if app.world().resource::<DemStatus>().finished {
            break;
        }
    }
    let status = app.world().resource::<DemStatus>();
    assert!(status.finished && status.error.is_none());
    assert_eq!(status.summary.as_ref().unwrap().steps, 25_000);
}

#[test]
fn a_passed_deadline_stops_play_but_not_single_steps_and_the_lab_run_stays_open_at_its_end() {
    // The lab's frame budget: a deadline already passed lets a playing tick take no step; steps
    // asked for one by one are still taken; with exit_when_finished off the app sends no
    // AppExit when the run ends (the window stays open on the last state).
    let scene = Scene::load(&root().join("scenes/fig4_5_normal.ron")).unwrap();
    let out = out_dir("app-deadline");
    let mut app = headless_app(&scene, &out, 1, false).unwrap();
    shearlab::app::runner::finish_plugins(&mut app);
    let step = |app: &bevy::app::App| app.world().resource::<DemStatus>().step;
    {
        let mut c = app.world_mut().resource_mut::<DemControl>();
        c.deadline = Some(std::time::Instant::now());
        c.exit_when_finished = false;
    }
    for _ in 0..5 {
        app.update();
    }
    assert_eq!(step(&app), 0, "no step after the deadline");
    {
        let mut c = app.world_mut().resource_mut::<DemControl>();
        c.paused = true;
        c.single_steps = 3;
    }
    app.update();
    assert_eq!(step(&app), 3, "single steps ignore the deadline");
    {
        let mut c = app.world_mut().resource_mut::<DemControl>();
        c.paused = false;
        c.deadline = None;
    }
    let mut exited = false;
    for _ in 0..10_000 {
        app.update();
        exited |= app.should_exit().is_some();
        if app.world().resource::<DemStatus>().finished {
            break;
        }
    }
    app.update();
    exited |= app.should_exit().is_some();
    assert!(app.world().resource::<DemStatus>().finished);
    assert!(!exited, "the lab's run does not exit the app at its end");
}

#[test]
fn a_thread_count_beyond_the_bound_is_refused() {
    // issue #16: `--threads 100000` started that many threads and seemed to hang.
    let scene = Scene::load(&root().join("scenes/hertz_impact.ron")).unwrap();
    let st = scene.build(1).unwrap().state;
    let max = shearlab::dem::sim::MAX_THREADS;
    for bad in [0, max + 1, 100_000] {
        let err = shearlab::dem::Simulation::new(st.clone(), bad).err().expect("refused").to_string();
        assert!(err.contains(&format!("threads: {bad} must lie in 1..={max}")), "{err}");
    }
    assert!(shearlab::dem::Simulation::new(st, max).is_ok());
    // The command line says so before anything runs.
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_shearlab"))
        .args(["run", "scenes/hertz_impact.ron", "--threads", "100000", "--out"])
        .arg(out_dir("threads-refused"))
        .current_dir(root())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains(&format!("100000 is not a thread count in 1..={max}")), "{stderr}");
}

#[test]
fn a_damaged_saved_state_is_refused_when_read_back() {
    // issue #16: a state file whose `radius` array was one short panicked `homogenise` and
    // `band`. Every saved state is now checked as it is read: lengths, values and indices.
    let scene = Scene::load(&root().join("scenes/dense_box.ron")).unwrap();
    let st = scene.build(1).unwrap().state;
    let dir = out_dir("damaged-state");
    std::fs::create_dir_all(&dir).unwrap();
    let path = shearlab::io::run_files::write_state(&dir, &st).unwrap();
    assert!(shearlab::io::study_files::load_state(&dir, st.step).is_ok());
    let good: serde_json::Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    let damage = |edit: &dyn Fn(&mut serde_json::Value)| {
        let mut v = good.clone();
        edit(&mut v);
        std::fs::write(&path, serde_json::to_vec(&v).unwrap()).unwrap();
        shearlab::io::study_files::load_state(&dir, st.step).err().expect("refused").to_string()
    };
    let short = damage(&|v| {
        v["particles"]["radius"].as_array_mut().unwrap().pop();
    });
    assert!(short.contains("not a valid state") && short.contains("different lengths"), "{short}");
    let negative = damage(&|v| v["particles"]["radius"][3] = serde_json::json!(-1e-3));
    assert!(negative.contains("particle 3: radius -0.001 m must be positive"), "{negative}");
    let material = damage(&|v| v["particles"]["material"][5] = serde_json::json!(99));
    assert!(material.contains("particle 5: material index 99 out of range"), "{material}");
    let pair = damage(&|v| v["pairs"][0]["j"] = serde_json::json!(1_000_000));
    assert!(pair.contains("pair contact") && pair.contains("1000000"), "{pair}");
}

fn shearlab(args: &[&str], out: &Path) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_shearlab")).args(args).arg("--out").arg(out).current_dir(root()).output().unwrap()
}

#[test]
fn a_folder_with_another_runs_outputs_is_refused_unless_forced() {
    // issue #16: a second run into a used folder kept the first one's summary ("completed")
    // next to its own partial files, and `homogenise` paired states of the two runs.
    let dir = out_dir("used-folder");
    let first = shearlab(&["run", "scenes/hertz_impact.ron", "--quiet"], &dir);
    assert!(first.status.success(), "{}", String::from_utf8_lossy(&first.stderr));
    // A saved state of that run, and a file of the user's.
    std::fs::create_dir_all(dir.join("states")).unwrap();
    std::fs::write(shearlab::io::run_files::state_file(&dir, 7), "{}").unwrap();
    std::fs::write(dir.join("notes.txt"), "mine").unwrap();
    let again = shearlab(&["run", "scenes/fig4_5_normal.ron", "--quiet"], &dir);
    let stderr = String::from_utf8_lossy(&again.stderr);
    assert!(!again.status.success(), "a used folder was run into");
    for part in [
        dir.display().to_string().as_str(),
        "holds another run's outputs",
        "completed run of scenes/hertz_impact.ron",
        "summary.json",
        "--force",
    ] {
        assert!(stderr.contains(part), "{stderr}\nlacks {part}");
    }
    // Nothing was touched.
    let summary: RunSummary = serde_json::from_slice(&read(&dir, "summary.json")).unwrap();
    assert!(summary.scene.ends_with("hertz_impact.ron"));
    // --force removes the earlier run's files (its state included), keeps the user's, and the
    // new run's outputs are all that is left of runs.
    let forced = shearlab(&["run", "scenes/fig4_5_normal.ron", "--quiet", "--force"], &dir);
    assert!(forced.status.success(), "{}", String::from_utf8_lossy(&forced.stderr));
    let summary: RunSummary = serde_json::from_slice(&read(&dir, "summary.json")).unwrap();
    assert!(summary.scene.ends_with("fig4_5_normal.ron") && summary.status == "completed");
    assert_eq!(read(&dir, "notes.txt"), b"mine");
    // hertz_impact's chart and the saved state are gone (fig4_5_normal writes neither).
    assert!(!dir.join("states").exists() && !dir.join("force_time.png").exists());
    let mut left: Vec<String> =
        std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).filter(|n| n != "notes.txt").collect();
    left.sort();
    let mut expected: Vec<String> = summary.outputs.iter().cloned().chain(["summary.json".to_string()]).collect();
    expected.sort();
    assert_eq!(left, expected);
}

#[test]
fn runs_that_overlap_too_far_stop_with_the_grain_and_a_hint() {
    // issue #16: grains starting at 90 % overlap completed, leaving at 1.9 km/s; a grain shot
    // into a rigid floor at 1e4 m/s went 2.4 radii through it and the run completed.
    for (file, partner) in [("overlap_start.ron", "with particle 1"), ("floor_shot.ron", "with wall 'floor'")] {
        let scene = Scene::load(&root().join("tests/fixtures").join(file)).unwrap();
        let s = run_scene(&scene, &out_dir(file), 1, false).unwrap();
        assert_eq!(s.status, "failed", "{file}");
        let err = s.error.unwrap();
        assert!(err.contains("overlap of particle 0") && err.contains(partner) && err.contains("beyond 1"), "{file}: {err}");
        assert!(err.contains("time step") && err.contains("too large for the impact speed"), "{file}: {err}");
    }
}
