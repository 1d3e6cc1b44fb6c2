//! The headless runner and the scene format, end to end: every shipped scene runs, runs are
//! bitwise reproducible (also across thread counts), bad scenes are refused with their
//! location, a failed run keeps its outputs, and the ECS app obeys play/pause/step.

use std::path::{Path, PathBuf};

use shearlab::app::runner::{DemControl, DemSimulation, DemStatus, headless_app, run_scene, run_to_end};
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
            // The experiment scenes run in `every_experiment_scene_runs_shortened`.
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
        let stem = f.file_stem().unwrap().to_string_lossy().into_owned();
        if let Some(check) = FIG_4_5.iter().find(|(name, _)| *name == stem) {
            (check.1)(&contact_rows(&out));
        }
    }
}

/// Steps each experiment scene takes in [`every_experiment_scene_runs_shortened`].
const SHORT_STEPS: u64 = 200;

#[test]
fn every_experiment_scene_runs_shortened() {
    // Every shipped experiment scene, prepared as written (inflation to its coordination) and
    // then run for the simulated time of SHORT_STEPS steps: the end of the run (experiment.csv,
    // experiment.json, the summary, the reference state if loading began) must be written as
    // for a full run. The full-size scenes (4 355 and 6 720 grains) take over a minute each to
    // prepare (`shearlab check scenes/uniaxial_compression.ron`: 85 s release on this 2-core
    // machine), ten of them beyond CI's budget: they are parsed and checked (every cross-field
    // check and the specimen plan, what `shearlab run` refuses on before preparing), and their
    // reduced variants (1 200–1 400 grains, ~2.5 s each), the same files with fewer grains,
    // run here.
    let files = scene_files(&root().join("scenes"));
    let mut ran = 0;
    for f in files {
        let scene = Scene::load(&f).unwrap_or_else(|e| panic!("{e}"));
        let Some(specimen) = &scene.file.specimen else { continue };
        assert!(scene.specimen_plan().unwrap_or_else(|e| panic!("{e}")).is_some());
        if specimen.count > SHORT_RUN_MAX_GRAINS {
            continue;
        }
        let stem = f.file_stem().unwrap().to_string_lossy().into_owned();
        let out = out_dir(&format!("short-{stem}"));
        let mut app = headless_app(&scene, &out, 1, false).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
        let dt = app.world().resource::<DemSimulation>().0.state.dt;
        {
            let mut clock = app.world_mut().resource_mut::<shearlab::app::runner::DemClock>();
            clock.end_time = SHORT_STEPS as f64 * dt;
            clock.output_interval = clock.end_time / 4.0;
        }
        let s = run_to_end(app, &out).unwrap();
        assert_eq!(s.status, "completed", "{stem}: {:?}", s.error);
        // The stages and an automatic step change the step (the container's removal and a bond
        // stage lower it, `Auto` follows the running limit either way): the run ends at the
        // simulated time of SHORT_STEPS initial steps, within its last step.
        let last = timeseries_columns(&out, &["t", "dt"]).last().unwrap().clone();
        let (t_end, dt_last) = (last[0], last[1]);
        assert!(
            s.steps > 0 && (t_end - SHORT_STEPS as f64 * dt).abs() <= dt_last,
            "{stem}: {} steps, ends at t = {t_end:e} s (last step {dt_last:e} s)",
            s.steps
        );
        for o in s.outputs.iter().chain(["experiment.csv", "experiment.json"].iter().map(|s| s.to_string()).collect::<Vec<_>>().iter()) {
            assert!(out.join(o).is_file(), "{stem}: {o} missing");
        }
        // A run that reached its loading stage (the bonded cylinder relaxes within ~130 steps)
        // saved the reference state every later analysis needs, and it reads back.
        let record = shearlab::io::experiment_files::ExperimentSummary::read(&out).unwrap();
        if let Some(step) = record.load_start_step {
            shearlab::io::study_files::load_state(&out, step).unwrap_or_else(|e| panic!("{stem}: {e}"));
        }
        ran += 1;
    }
    assert!(ran >= 8, "{ran} reduced experiment scenes ran");
}

/// Specimens of at most this many grains are prepared and run in CI (the reduced variants,
/// 1 200–1 400 grains).
const SHORT_RUN_MAX_GRAINS: usize = 2000;

/// The columns of `contacts.csv` by name, one map per row, and the trace each row belongs to.
struct ContactRows {
    header: Vec<String>,
    rows: Vec<Vec<f64>>,
}

impl ContactRows {
    fn col(&self, name: &str) -> usize {
        self.header.iter().position(|h| h == name).unwrap_or_else(|| panic!("contacts.csv has no {name}"))
    }

    /// The rows of trace `k`: values of `names`.
    fn of(&self, k: usize, names: &[&str]) -> Vec<Vec<f64>> {
        let at: Vec<usize> = names.iter().map(|n| self.col(n)).collect();
        let trace = self.col("trace");
        self.rows.iter().filter(|r| r[trace] == k as f64).map(|r| at.iter().map(|&c| r[c]).collect()).collect()
    }
}

fn contact_rows(out: &Path) -> ContactRows {
    let mut r = csv::Reader::from_path(out.join("contacts.csv")).unwrap();
    let header: Vec<String> = r.headers().unwrap().iter().map(String::from).collect();
    let rows = r.records().map(|row| row.unwrap().iter().map(|v| v.parse::<f64>().unwrap_or(f64::NAN)).collect()).collect();
    ContactRows { header, rows }
}

type Fig45Check = fn(&ContactRows);

/// The Fig 4.5 scenes' curves against the closed forms of their laws (the scenes' headers give
/// the numbers; SI here).
const FIG_4_5: [(&str, Fig45Check); 3] =
    [("fig4_5_normal", fig4_5_normal), ("fig4_5_tangential", fig4_5_tangential), ("fig4_5_rolling", fig4_5_rolling)];

/// Relative agreement asked of a force the law computes from the very overlap, spring or
/// angle written beside it: both are the same f64 state, printed with round-trip precision, so
/// only the rounding of the law's few operations separates them (~1e-15); 1e-9 leaves room
/// for the order of operations and catches any change of the law's form or constants.
const SAME_STATE: f64 = 1e-9;

fn close(got: f64, want: f64, tol: f64) -> bool {
    (got - want).abs() <= tol * want.abs().max(f64::MIN_POSITIVE)
}

fn fig4_5_normal(c: &ContactRows) {
    // Hertz (4.15): F = 4/3 E* √R* δ^{3/2}, E* = E/(2(1 − ν²)), R* = r1 r2/(r1 + r2); linear
    // (4.16): F = K δ. No damping: the elastic laws exactly.
    let (e, nu, r1, r2, k): (f64, f64, f64, f64, f64) = (9.4e10, 0.1, 0.2e-3, 0.4e-3, 3.58077e6);
    let e_star = e / (2.0 * (1.0 - nu * nu));
    let r_star = r1 * r2 / (r1 + r2);
    for (trace, law) in [(0, "Hertz"), (1, "linear")] {
        let rows = c.of(trace, &["overlap", "normal_force"]);
        let touching: Vec<&Vec<f64>> = rows.iter().filter(|r| r[0] > 0.0).collect();
        assert!(touching.len() > 100, "{law}: {} touching rows", touching.len());
        for r in &touching {
            let want = if trace == 0 { 4.0 / 3.0 * e_star * r_star.sqrt() * r[0].powf(1.5) } else { k * r[0] };
            assert!(close(r[1], want, SAME_STATE), "{law}: F = {} N at δ = {} m, the law gives {want} N", r[1], r[0]);
        }
        for r in rows.iter().filter(|r| r[0] <= 0.0) {
            assert_eq!(r[1], 0.0, "{law}: a force across a gap: {r:?}");
        }
        // The end point of the figure: δ = 0.12 r1 = 0.024 mm, F = 85.94 N on both laws (K was
        // chosen so). The overlap grows by v Δt = 1e-9 m a step; 1e-3 relative covers the
        // last output row's position within an output interval's rounding.
        let last = rows.last().unwrap();
        assert!(close(last[0], 0.024e-3, 1e-3) && close(last[1], 85.94, 1e-3), "{law}: ends at {last:?}");
    }
}

fn fig4_5_tangential(c: &ContactRows) {
    // (4.17), (4.18): |f_t| = K_t |u_t| (K_t = 500 N/mm), sticking while K_t |u_t| ≤ μ_s f_n,
    // sliding at μ_d f_n with the spring held at μ_d f_n / K_t. f_n is the constant Hertz force
    // at δ = 0.002 mm, 2.067 N.
    let k_t = 5e5;
    for (trace, mu_s, mu_d) in [(0, 0.24, 0.24), (1, 0.24, 0.192)] {
        let rows = c.of(trace, &["normal_force", "tangential_force", "tangential_spring", "tangential_displacement", "sliding"]);
        let slid = rows.iter().position(|r| r[4] == 1.0).unwrap_or_else(|| panic!("trace {trace} never slides"));
        assert!(slid > 10 && rows[slid..].iter().all(|r| r[4] == 1.0), "trace {trace}: slides from row {slid} and must keep sliding");
        for r in &rows {
            assert!(close(r[0], 2.067, 1e-3), "trace {trace}: f_n = {} N, not the Hertz force at 0.002 mm", r[0]);
            assert!(close(r[1], k_t * r[2], SAME_STATE), "trace {trace}: |f_t| = {} N, K_t |u_t| = {} N", r[1], k_t * r[2]);
            assert!(r[1] <= mu_s * r[0] * (1.0 + SAME_STATE), "trace {trace}: |f_t| = {} N above μ_s f_n", r[1]);
        }
        // Before the first slip the spring is the whole tangential displacement: the slope K_t
        // of the figure's first branch.
        for r in &rows[..slid] {
            assert!(close(r[1], k_t * r[3], SAME_STATE), "trace {trace}: stick branch |f_t| = {} N at |u| = {} m", r[1], r[3]);
        }
        for r in &rows[slid..] {
            assert!(close(r[1], mu_d * r[0], SAME_STATE), "trace {trace}: sliding |f_t| = {} N, μ_d f_n = {} N", r[1], mu_d * r[0]);
        }
    }
}

fn fig4_5_rolling(c: &ContactRows) {
    // (4.19)–(4.24): |m| = K_φ |φ_r| with K_φ = K R²/4, R = c_s r_ij, capped at ζ f_n R/4
    // (ζ = 2.1), beyond which the spring is held at the cap (rolling_plastic). K = 94 000 N/mm,
    // r_ij = 2 r1 r2/(r1 + r2) = 0.5333 mm (MODEL.md §2, (4.14)); f_n = K δ = 9.4 N at
    // δ = 1e-4 mm.
    let (k, r_ij, zeta) = (9.4e7, 2.0 * 0.2e-3 * 0.4e-3 / 0.6e-3, 2.1);
    for (trace, c_s) in [(0, 0.5), (1, 1.0)] {
        let r = c_s * r_ij;
        let k_phi = k * r * r / 4.0;
        let rows = c.of(trace, &["normal_force", "rolling_moment", "rolling_spring", "rolling_angle", "rolling_plastic"]);
        let plastic = rows.iter().position(|x| x[4] == 1.0).unwrap_or_else(|| panic!("c_s = {c_s}: never plastic"));
        assert!(plastic > 10, "c_s = {c_s}: plastic from row {plastic}");
        for x in &rows {
            assert!(close(x[0], 9.4, 1e-6), "c_s = {c_s}: f_n = {} N", x[0]);
            assert!(close(x[1], k_phi * x[2], SAME_STATE), "c_s = {c_s}: |m| = {}, K_φ |φ_r| = {}", x[1], k_phi * x[2]);
            assert!(x[1] <= zeta * x[0] * r / 4.0 * (1.0 + SAME_STATE), "c_s = {c_s}: |m| = {} above the cap", x[1]);
        }
        for x in &rows[..plastic] {
            assert!(close(x[1], k_phi * x[3], SAME_STATE), "c_s = {c_s}: elastic |m| = {} at angle {}", x[1], x[3]);
        }
        for x in rows[plastic..].iter().filter(|x| x[4] == 1.0) {
            assert!(close(x[1], zeta * x[0] * r / 4.0, SAME_STATE), "c_s = {c_s}: plastic |m| = {}, cap {}", x[1], zeta * x[0] * r / 4.0);
        }
    }
}

fn read(dir: &Path, name: &str) -> Vec<u8> {
    std::fs::read(dir.join(name)).unwrap_or_else(|e| panic!("{}: {e}", dir.join(name).display()))
}

/// `scene` run to its end on `threads` into the output folder `tag`, the pool's threshold
/// lowered to 0 so that two threads step in parallel even below PARALLEL_MIN_PARTICLES.
fn run_with_pool(scene: &Scene, tag: &str, threads: usize) -> (PathBuf, RunSummary) {
    let out = out_dir(tag);
    let mut app = headless_app(scene, &out, threads, false).unwrap();
    app.world_mut().resource_mut::<DemSimulation>().0.set_parallel_threshold(0);
    let s = run_to_end(app, &out).unwrap();
    assert_eq!(s.status, "completed", "{tag}: {:?}", s.error);
    (out, s)
}

#[test]
fn particle_chunks_give_both_threads_work_and_keep_the_shipped_specimens_balanced() {
    use shearlab::dem::sim::particle_chunk;
    // The determinism test below runs the 1 000-grain dense box on two threads: it must
    // split into several chunks, or the second thread would have nothing to do.
    assert!(1000usize.div_ceil(particle_chunk(1000)) >= 2, "the dense box is one chunk");
    // Two threads on the 6 720-grain biaxial specimens: with k chunks the slower thread
    // takes ceil(k/2) of them, so an even split needs k even or large.
    let k = 6720usize.div_ceil(particle_chunk(6720));
    assert!(k % 2 == 0 || k >= 14, "6 720 grains in {k} chunks: two threads split {}:{}", k.div_ceil(2), k / 2);
    for n in [1, 1000, 4096, 6720, 10_000, 50_000, 1 << 20] {
        let c = particle_chunk(n);
        assert!(c.is_power_of_two() && (256..=1024).contains(&c), "{n} grains: chunk {c}");
    }
}

#[test]
fn same_scene_twice_gives_identical_files_on_any_thread_count() {
    // The tangential demonstration (history, sliding) and the dense box (1000 grains, walls,
    // neighbour rebuilds, damping): traces and time series must match byte for byte. Both are
    // below PARALLEL_MIN_PARTICLES (4 096), where a 2-thread run would step serially (issue
    // #16): the pool's threshold is lowered to 0 for these runs, and the 2-thread run's
    // summary must say the pool ran.
    for (name, file) in [("tangential", "fig4_5_tangential.ron"), ("dense", "dense_box.ron")] {
        let scene = Scene::load(&root().join("scenes").join(file)).unwrap();
        let runs: Vec<(PathBuf, RunSummary)> = [(1, "a"), (1, "b"), (2, "c")]
            .iter()
            .map(|&(threads, tag)| run_with_pool(&scene, &format!("det-{name}-{tag}"), threads))
            .collect();
        let pool = |s: &RunSummary| s.systems.iter().find(|c| c.system == "thread pool").expect("a thread-pool entry").clone();
        assert!(!pool(&runs[0].1).on, "{name}: one thread uses no pool: {:?}", pool(&runs[0].1));
        let used = pool(&runs[2].1);
        assert!(used.on && used.reason.starts_with("2 threads"), "{name}: the 2-thread run stepped serially: {used:?}");
        for f in ["timeseries.csv", "contacts.csv", "trace.csv"] {
            if !runs[0].0.join(f).exists() {
                continue;
            }
            let a = read(&runs[0].0, f);
            assert!(a.len() > 100, "{name}/{f} is nearly empty");
            assert!(a == read(&runs[1].0, f), "{name}/{f}: two identical runs differ");
            assert!(a == read(&runs[2].0, f), "{name}/{f}: one thread and two threads differ");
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
    // Δt over the running critical step, which holds the Rayleigh step 1.29284e-5 s of the
    // glass grain (2.2743e-5 s is 1.759 × it): the ratio a user rescales the step by.
    assert!(err.contains("1.759 × the running critical step (Rayleigh wave step)"), "{err}");
    assert!(s.steps < 1000, "the guard took {} steps", s.steps);
    // Every row up to the failing step is there, the last one at that step.
    let series = std::fs::read_to_string(out.join("timeseries.csv")).unwrap();
    assert_eq!(series.lines().count() - 1, s.steps as usize + 1);
    assert!(series.lines().last().unwrap().split(',').nth(1) == Some(&s.steps.to_string()));
    // No row carries what the diverging step produced: every value of every row is finite.
    for line in series.lines().skip(1) {
        assert!(line.split(',').all(|v| v.parse::<f64>().is_ok_and(f64::is_finite)), "a corrupted row: {line}");
    }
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

#[test]
fn an_end_written_off_the_frame_thread_equals_the_inline_end() {
    // The lab writes a run's end (charts, band analysis, experiment.json, summary) on a worker
    // so that no frame waits on it: the files must be those the headless runner writes, and
    // the status must say "writing" until the summary arrives. A 200-grain cylinder with a short
    // relaxation and a short load, so that every experiment output is written.
    let scene = Scene::load(&root().join("tests/scenes/cylinder_200.ron")).unwrap();
    let run = |name: &str, off_thread: bool| -> (PathBuf, bool) {
        let out = out_dir(name);
        let mut app = headless_app(&scene, &out, 1, false).unwrap();
        shearlab::app::runner::finish_plugins(&mut app);
        app.world_mut().resource_mut::<DemControl>().end_outputs_off_thread = off_thread;
        let mut seen_writing = false;
        for _ in 0..100_000 {
            app.update();
            let status = app.world().resource::<DemStatus>();
            seen_writing |= status.writing_outputs;
            if status.finished && !status.writing_outputs {
                break;
            }
        }
        let status = app.world().resource::<DemStatus>();
        assert!(status.finished && status.error.is_none(), "{:?}", status.error);
        let summary = status.summary.as_ref().expect("the summary arrives");
        assert!(summary.outputs.iter().any(|o| o == "experiment.json"), "{:?}", summary.outputs);
        // The runner keeps the state at the start of loading for a renderer: the one it saved.
        let kept = app.world().resource::<shearlab::app::runner::DemExperimentFiles>().reference().expect("loading began").clone();
        let json: serde_json::Value = serde_json::from_slice(&read(&out, "experiment.json")).unwrap();
        assert_eq!(Some(kept.step), json["load_start_step"].as_u64());
        assert!(kept == shearlab::io::study_files::load_state(&out, kept.step).unwrap(), "the kept reference is the saved one");
        (out, seen_writing)
    };
    let (inline, inline_writing) = run("end-inline", false);
    let (worker, worker_writing) = run("end-off-thread", true);
    assert!(!inline_writing && worker_writing, "only the worker's run is seen writing");
    let files = |d: &Path| -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(d).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
        v.sort();
        v
    };
    assert_eq!(files(&inline), files(&worker));
    let json = |d: &Path, name: &str, wall: &[&str]| {
        let mut v: serde_json::Value = serde_json::from_slice(&read(d, name)).unwrap();
        for key in wall {
            // A key, or a path `a.b` into an object.
            let mut at = &mut v;
            let mut parts: Vec<&str> = key.split('.').collect();
            let last = parts.pop().unwrap();
            for p in parts {
                at = at.get_mut(p).unwrap();
            }
            assert!(at.as_object_mut().unwrap().remove(last).is_some(), "{name} has {key}");
        }
        v
    };
    for name in files(&inline) {
        match name.as_str() {
            // Wall times differ; everything else must not.
            "summary.json" => {
                let wall = ["wall_seconds", "particle_steps_per_second"];
                assert_eq!(json(&inline, &name, &wall), json(&worker, &name, &wall));
            }
            "experiment.json" => assert_eq!(
                json(&inline, &name, &["preparation.inflation_seconds"]),
                json(&worker, &name, &["preparation.inflation_seconds"])
            ),
            _ if Path::new(&name).is_dir() || inline.join(&name).is_dir() => {}
            _ => assert!(read(&inline, &name) == read(&worker, &name), "{name} differs"),
        }
    }
}

/// `scenes/dense_box.ron` with its time step replaced, run to the end (or its guard).
fn dense_box_with_step(step: &str, tag: &str) -> (PathBuf, RunSummary) {
    let path = root().join("scenes/dense_box.ron");
    let text = std::fs::read_to_string(&path).unwrap().replace("time_step: FractionOfCritical(0.1)", step);
    assert!(text.contains(step));
    let scene = Scene::parse(&path, text).unwrap();
    let out = out_dir(tag);
    let summary = match run_scene(&scene, &out, 1, false) {
        Ok(s) => s,
        Err(e) => panic!("{e}"),
    };
    (out, summary)
}

/// The columns `names` of `timeseries.csv`, row by row.
fn timeseries_columns(out: &Path, names: &[&str]) -> Vec<Vec<f64>> {
    let mut r = csv::Reader::from_path(out.join("timeseries.csv")).unwrap();
    let header = r.headers().unwrap().clone();
    let at: Vec<usize> = names.iter().map(|n| header.iter().position(|h| h == *n).unwrap_or_else(|| panic!("no column {n}"))).collect();
    r.records().map(|row| at.iter().map(|&k| row.as_ref().unwrap()[k].parse().unwrap()).collect()).collect()
}

#[test]
fn an_automatic_step_follows_the_running_critical_step() {
    // dense_box's pre-stressed packing: its network limit (block Gershgorin over the touching
    // contacts, Tsuji dashpots) is 2.3× below the set-up estimate, and it changes as the
    // packing relaxes against the walls. Under Auto(0.5) the step of every interval is half the
    // running critical step written at the row that starts it, to the last bit.
    let (out, s) = dense_box_with_step("time_step: Auto(0.5)", "auto-step");
    assert_eq!(s.status, "completed", "{:?}", s.error);
    assert!(s.time_step_warning.is_none(), "{:?}", s.time_step_warning);
    let rows = timeseries_columns(&out, &["step", "dt", "critical_dt"]);
    let mut changes = 0;
    for w in rows.windows(2) {
        let (before, after) = (&w[0], &w[1]);
        // The row's dt is the step that reached it: set at the previous row.
        assert_eq!(after[1], 0.5 * before[2], "at step {}", after[0]);
        assert!(after[1] <= 0.5 * after[2] * (1.0 + 0.05), "the step stays near half the limit: {after:?}");
        changes += usize::from(after[1] != before[1]);
    }
    assert!(changes >= rows.len() / 2, "the step follows the packing: {changes} changes in {} rows", rows.len());
    let smallest = rows.iter().map(|r| r[2]).fold(f64::INFINITY, f64::min);
    assert_eq!(s.running_critical_dt_min, Some(smallest));
    // The set-up estimate (the lightest grain against one partner) misses the coordination.
    let setup = s.critical_dt.unwrap();
    assert!(smallest < 0.6 * setup, "the network's limit is stricter than the set-up one: {smallest:e} vs {setup:e}");
}

#[test]
fn an_automatic_step_on_the_fastest_mode_steps_further_and_the_same_on_two_threads() {
    // dense_box under AutoModes(0.5): the step of every interval is half the running critical
    // step of the row that starts it, now the network's fastest mode by Lanczos, the same bits
    // on one thread and on two (the estimate is serial; the pool's threshold lowered to 0 so
    // the 2-thread run is parallel). Its limit lies above the Gershgorin bound that Auto(0.5)
    // follows on the same scene (the dense packing's fails at 1.85 × the bound: README,
    // *Where methods fail*), by more than the 1.3 × this test asks.
    let path = root().join("scenes/dense_box.ron");
    let text = std::fs::read_to_string(&path).unwrap().replace("time_step: FractionOfCritical(0.1)", "time_step: AutoModes(0.5)");
    assert!(text.contains("AutoModes(0.5)"));
    let scene = Scene::parse(&path, text).unwrap();
    let runs: Vec<(PathBuf, RunSummary)> =
        [(1, "a"), (2, "b")].iter().map(|&(threads, tag)| run_with_pool(&scene, &format!("auto-modes-{tag}"), threads)).collect();
    let (out, s) = &runs[0];
    assert!(read(out, "timeseries.csv") == read(&runs[1].0, "timeseries.csv"), "one thread and two threads differ");
    assert!(s.running_critical_mode.as_deref().is_some_and(|m| m.contains("Lanczos")), "{:?}", s.running_critical_mode);
    assert!(s.time_step_warning.is_none(), "{:?}", s.time_step_warning);
    let rows = timeseries_columns(out, &["step", "dt", "critical_dt"]);
    for w in rows.windows(2) {
        assert_eq!(w[1][1], 0.5 * w[0][2], "at step {}", w[1][0]);
    }
    let (_, bound) = dense_box_with_step("time_step: Auto(0.5)", "auto-modes-bound");
    let (sharp, gershgorin) = (s.running_critical_dt_min.unwrap(), bound.running_critical_dt_min.unwrap());
    eprintln!("smallest running limit: fastest mode {sharp:e} s, bound {gershgorin:e} s; steps {} against {}", s.steps, bound.steps);
    assert!(
        sharp > 1.3 * gershgorin && s.steps < bound.steps,
        "{sharp:e} against {gershgorin:e}; {} steps against {}",
        s.steps,
        bound.steps
    );
}

#[test]
fn an_automatic_step_follows_a_bond_stage_at_once_not_at_the_next_row() {
    // The reduced bonded cylinder under its automatic step (AutoModes(0.8) as shipped; measured
    // first under Auto(0.9)): its Bond stage joins every pair of
    // neighbours (~4 000 bonds) in one step, ~170 steps in, and the running critical step falls
    // 3.2× there (a grain with 31 bonds). Measured before the fix: the step kept its unbonded
    // value until the next output row and the guard stopped the run 0 rows later at 3.2× the
    // limit. One row in the middle of 800 initial steps, none near the stage: the step must
    // follow at the stage itself. Δt over the running limit at every row (the summary's worst)
    // stays below 1: at most the safety (≤ 0.9) × the limit when set, times the limit's fall
    // until the next row (a few per cent in 400 steps of 0.06 % strain; 1 leaves a 10 % margin).
    let path = root().join("scenes/uniaxial_compression_small.ron");
    let scene = Scene::load(&path).unwrap();
    let safety = scene.file.time_step.auto_safety().expect("the shipped bonded cylinder's step is automatic");
    assert!(safety <= 0.9, "safety {safety}");
    let out = out_dir("auto-step-bonds");
    let mut app = headless_app(&scene, &out, 1, false).unwrap_or_else(|e| panic!("{e}"));
    let dt0 = app.world().resource::<DemSimulation>().0.state.dt;
    {
        let mut clock = app.world_mut().resource_mut::<shearlab::app::runner::DemClock>();
        clock.end_time = 800.0 * dt0;
        clock.output_interval = clock.end_time / 2.0;
    }
    let s = run_to_end(app, &out).unwrap();
    assert_eq!(s.status, "completed", "{:?}", s.error);
    let record = shearlab::io::experiment_files::ExperimentSummary::read(&out).unwrap();
    assert!(record.bonds_intact > 1000, "the Bond stage ran: {} bonds", record.bonds_intact);
    let (worst, at) = s.largest_dt_ratio.expect("rows were written");
    assert!(worst < 1.0, "Δt reached {worst:.3} × the running critical step at step {at}");
    let rows = timeseries_columns(&out, &["dt"]);
    let last = rows.last().unwrap()[0];
    assert!(last < 0.5 * dt0, "the bonded step {last:e} s is the unbonded one {dt0:e} s");
}

#[test]
fn an_automatic_step_stays_below_the_limit_while_a_confined_packing_densifies_between_rows() {
    // rolling_cs0_small for its first 3 ms: the relaxed packing densifies under the
    // frictionless confinement and its running critical step falls within one 1 ms row
    // (11 000 steps): the Gershgorin bound (Auto) by 20 %, the fastest mode (AutoModes, as
    // shipped) by 9 % (the bound counts the new contacts at every grain they touch). Set at rows
    // only, Auto(0.9)'s step reached 1.13 × the limit by the next row (measured); raised at the
    // frictionless stage's start, 1.69 ×. Checked every AUTO_STEP_CHECK_STEPS steps and never
    // raised between rows, the step keeps what the limit can lose between two checks (< 500
    // steps) from carrying it past the limit. For the bound that loss is not small: one new
    // contact at a grain with z others lowers it by up to 1 − √(z/(z+1)), 11 % at z = 4, so
    // Auto's step must stay below the limit (measured 0.924 ×; a change of the force sums'
    // order by round-off moved it from ≤ 0.909; 1.13 × at rows only). The fastest mode moves
    // less (9 % over the row, 0.4 % between checks): AutoModes' step stays within 5 % of its
    // safety factor (measured 0.8035 = 1.004 ×; at rows only 0.881 = 1.10 ×).
    let path = root().join("scenes/rolling_cs0_small.ron");
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(
        text.contains("    duration: 120,") && text.contains("time_step: AutoModes(0.8)"),
        "rolling_cs0_small.ron changed: update the edit here"
    );
    for (step, fall, allowed) in [("time_step: Auto(0.9)", 0.85, 1.0), ("time_step: AutoModes(0.8)", 0.95, 0.8 * 1.05)] {
        let edited = text.replace("    duration: 120,", "    duration: 3,").replace("time_step: AutoModes(0.8)", step);
        let scene = Scene::parse(&path, edited).unwrap();
        let safety = scene.file.time_step.auto_safety().unwrap();
        let out = out_dir(&format!("auto-step-densifying-{}", safety));
        let s = run_scene(&scene, &out, 1, false).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(s.status, "completed", "{step}: {:?}", s.error);
        let (worst, at) = s.largest_dt_ratio.expect("rows were written");
        assert!(worst < allowed, "{step}: Δt reached {worst:.3} × the running critical step at step {at}");
        // The limit did fall between rows (else the test shows nothing).
        let rows = timeseries_columns(&out, &["critical_dt"]);
        let (first, least) = (rows[1][0], rows.iter().skip(1).map(|r| r[0]).fold(f64::INFINITY, f64::min));
        assert!(least < fall * first, "{step}: the limit fell only from {first:e} to {least:e} s");
    }
}

#[test]
fn a_fixed_step_beyond_the_running_critical_step_is_reported() {
    // The same packing at half the set-up estimate (the lightest grain against one partner):
    // the set-up check passes, but the step is above the contact network's limit, 0.43 of
    // the set-up estimate here. The summary says so at the first such row.
    let (_, s) = dense_box_with_step("time_step: FractionOfCritical(0.5)", "fixed-step-warning");
    let w = s.time_step_warning.expect("reported");
    assert!(w.contains("exceeds the running critical step") && w.contains("contact network at grain"), "{w}");
    // The worst row, not only the first: with a fixed Δt it is the row of the smallest
    // running limit, Δt / running_critical_dt_min.
    let (worst, at) = s.largest_dt_ratio.expect("rows were written");
    let dt = s.dt;
    eprintln!("largest Δt / running critical step {worst:.3} at step {at}");
    assert!(worst > 1.0 && (worst / (dt / s.running_critical_dt_min.unwrap()) - 1.0).abs() < 1e-12, "largest ratio {worst}");
    let (_, ok) = dense_box_with_step("time_step: FractionOfCritical(0.1)", "fixed-step-fine");
    assert!(ok.time_step_warning.is_none(), "{:?}", ok.time_step_warning);
    let (fine, _) = ok.largest_dt_ratio.unwrap();
    assert!(fine < 1.0, "0.1 of the set-up estimate is within the running limit: {fine}");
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

#[test]
fn a_library_run_into_a_used_folder_is_refused_and_runs_once_cleared() {
    // Not only the CLI: every run (`DemRun::new`, hence `run_scene`, `headless_app`, the lab)
    // refuses a folder holding another run's outputs, so two runs' files never mix.
    let scene = Scene::load(&root().join("scenes/fig4_5_normal.ron")).unwrap();
    let out = out_dir("used-folder-library");
    assert_eq!(run_scene(&scene, &out, 1, false).unwrap().status, "completed");
    let err = run_scene(&scene, &out, 1, false).map(|s| s.status).unwrap_err().to_string();
    assert!(err.contains("holds another run's outputs") && err.contains("summary.json"), "{err}");
    shearlab::io::run_files::claim_run_dir(&out, true).unwrap();
    assert_eq!(run_scene(&scene, &out, 1, false).unwrap().status, "completed");
}

#[test]
fn a_listing_piped_into_a_reader_that_stops_ends_quietly() {
    // `shearlab check scene | head -1`: the reader closes the pipe before the listing ends.
    // Rust ignores SIGPIPE, so the next println! failed and the command panicked with a
    // backtrace (exit 101); it now ends as Unix tools do, by SIGPIPE, with nothing on stderr
    // about a panic. The reader here closes at once, before the first line.
    use std::os::unix::process::ExitStatusExt;
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_shearlab"))
        .arg("check")
        .arg(root().join("scenes/biaxial_unbonded_small.ron"))
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert_eq!(out.status.signal(), Some(13), "ended by SIGPIPE, not {:?}; stderr: {stderr}", out.status);
}
