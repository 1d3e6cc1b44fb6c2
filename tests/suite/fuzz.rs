//! Mutated inputs through every loader (issue #16, item 4): scene files, saved states, the run
//! folder's files (summary.json, experiment.json, experiment.csv, band.json), grading curves
//! and recordings. Each case must end in `Ok` or an error: a panic or a case that does not end
//! within [`WATCHDOG`] fails the test, naming the input (written to `target/test-out/fuzz/`).
//!
//! Deterministic: a fixed number of cases per kind, drawn from `shearlab::dem::rng::Rng` with
//! fixed seeds, so a failure reproduces by its case number. Except the recordings: the seed
//! recording is made afresh and rerun writes random ids and wall-clock times into it, so the
//! same mutation lands on slightly different bytes from run to run (its failing inputs are
//! kept, as for every kind). The budget keeps the module to a
//! few seconds of CI time; `SHEARLAB_FUZZ_CASES=<n>` multiplies it by hand (n × the CI budget).

use std::collections::BTreeMap;
use std::panic::AssertUnwindSafe;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::Duration;

use shearlab::dem::rng::Rng;
use shearlab::io::scene::Scene;

/// A case that runs longer than this is a hang. The slowest legitimate cases (building a
/// mutated packing of up to 4 000 grains, or the 200-grain specimen by inflation) take about a
/// second here (release; our crate is built at opt-level 3 in CI too); 20 s leaves room for a
/// loaded CI machine and the unoptimised parsers of the debug profile.
const WATCHDOG: Duration = Duration::from_secs(20);

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn out_dir(name: &str) -> PathBuf {
    let d = root().join("target/test-out/fuzz").join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The CI budget times `SHEARLAB_FUZZ_CASES` (default 1).
fn budget(ci: usize) -> usize {
    ci * std::env::var("SHEARLAB_FUZZ_CASES").ok().and_then(|s| s.parse().ok()).unwrap_or(1)
}

/// How the cases of one kind ended.
#[derive(Default)]
struct Tally {
    ok: usize,
    refused: usize,
    /// Panics and hangs: (case, what).
    failures: Vec<String>,
    /// A few error messages, to show what the loaders say.
    samples: BTreeMap<String, usize>,
}

impl Tally {
    fn report(&self, kind: &str) {
        eprintln!(
            "fuzz {kind}: {} cases, {} accepted, {} refused, {} panics/hangs",
            self.total(),
            self.ok,
            self.refused,
            self.failures.len()
        );
    }

    fn total(&self) -> usize {
        self.ok + self.refused + self.failures.len()
    }

    fn assert_clean(&self, kind: &str) {
        self.report(kind);
        assert!(
            self.failures.is_empty(),
            "{kind}: {} of {} cases panicked or hung:\n{}",
            self.failures.len(),
            self.total(),
            self.failures.join("\n")
        );
    }
}

/// Runs `f` on its own thread under the watchdog: `Ok(result)` or a description of the panic
/// or the hang. A hung thread is left running (the test fails anyway).
fn guarded<T: Send + 'static>(f: impl FnOnce() -> T + Send + 'static) -> Result<T, String> {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let r = std::panic::catch_unwind(AssertUnwindSafe(f));
        let _ = tx.send(r);
    });
    match rx.recv_timeout(WATCHDOG) {
        Ok(Ok(v)) => Ok(v),
        Ok(Err(p)) => Err(format!(
            "panicked: {}",
            p.downcast_ref::<String>().cloned().or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string())).unwrap_or_default()
        )),
        Err(_) => Err(format!("did not end within {WATCHDOG:?}")),
    }
}

/// Records one case: `outcome` of the input saved as `input` (a file under the fuzz folder).
fn tally(t: &mut Tally, case: &str, input: &Path, outcome: Result<Result<(), String>, String>) {
    match outcome {
        Ok(Ok(())) => t.ok += 1,
        Ok(Err(e)) => {
            t.refused += 1;
            let head: String = e.chars().take(60).collect();
            *t.samples.entry(head).or_default() += 1;
        }
        Err(why) => t.failures.push(format!("  {case} ({}): {why}", input.display())),
    }
}

/// Values that break loaders: overflow, sign, NaN/inf spelled the ways RON and JSON might
/// accept, zero, the largest u64, a tiny step, a fraction where an integer belongs.
const SPECIAL: &[&str] = &["1e308", "-1", "NaN", "inf", "-inf", "0", "18446744073709551615", "1e-300", "-0", "2.5", "99", "1e9", "-1e-3"];

/// The byte ranges of the numbers in `text` (an optional sign, digits, a fraction, an exponent).
fn numbers(text: &str) -> Vec<(usize, usize)> {
    let b = text.as_bytes();
    let mut out = vec![];
    let mut i = 0;
    while i < b.len() {
        let starts = b[i].is_ascii_digit() && (i == 0 || !(b[i - 1].is_ascii_alphanumeric() || b[i - 1] == b'_'));
        if !starts {
            i += 1;
            continue;
        }
        let start = if i > 0 && b[i - 1] == b'-' { i - 1 } else { i };
        let mut j = i;
        while j < b.len()
            && (b[j].is_ascii_digit()
                || b[j] == b'.'
                || b[j] == b'e'
                || b[j] == b'E'
                || ((b[j] == b'-' || b[j] == b'+') && matches!(b[j - 1], b'e' | b'E')))
        {
            j += 1;
        }
        out.push((start, j));
        i = j;
    }
    out
}

fn pick<'a, T>(rng: &mut Rng, v: &'a [T]) -> &'a T {
    &v[(rng.next_u64() % v.len() as u64) as usize]
}

/// One to three text mutations of `text`; returns the mutant and what was done.
fn mutate_text(rng: &mut Rng, text: &str) -> (String, String) {
    let mut t = text.to_string();
    let mut done = vec![];
    for _ in 0..1 + rng.next_u64() % 3 {
        if t.is_empty() {
            break;
        }
        let kind = rng.next_u64() % 7;
        match kind {
            // A number replaced by a special value (the most telling mutation: twice as often).
            0 | 1 => {
                let nums = numbers(&t);
                if nums.is_empty() {
                    continue;
                }
                let &(a, b) = pick(rng, &nums);
                let v = *pick(rng, SPECIAL);
                done.push(format!("number '{}' at byte {a} -> {v}", &t[a..b]));
                t.replace_range(a..b, v);
            }
            // A byte flipped (lossily back to text: the loaders take UTF-8).
            2 => {
                let at = (rng.next_u64() % t.len() as u64) as usize;
                let mut bytes = t.into_bytes();
                let bit = 1u8 << (rng.next_u64() % 8);
                bytes[at] ^= bit;
                done.push(format!("byte {at} ^= {bit:#04x}"));
                t = String::from_utf8_lossy(&bytes).into_owned();
            }
            // Cut short.
            3 => {
                let mut at = (rng.next_u64() % t.len() as u64) as usize;
                while !t.is_char_boundary(at) {
                    at -= 1;
                }
                done.push(format!("truncated at byte {at}"));
                t.truncate(at);
            }
            // A line deleted or doubled.
            4 | 5 => {
                let lines: Vec<&str> = t.lines().collect();
                let k = (rng.next_u64() % lines.len() as u64) as usize;
                let mut v: Vec<String> = lines.iter().map(|s| s.to_string()).collect();
                if kind == 4 {
                    v.remove(k);
                    done.push(format!("line {} deleted", k + 1));
                } else {
                    v.insert(k, lines[k].to_string());
                    done.push(format!("line {} doubled", k + 1));
                }
                t = v.join("\n");
            }
            // A word replaced by another word of the same text (a field or variant name moved).
            _ => {
                let words: Vec<(usize, usize)> = word_spans(&t);
                if words.len() < 2 {
                    continue;
                }
                let &(a, b) = pick(rng, &words);
                let &(c, d) = pick(rng, &words);
                let w = t[c..d].to_string();
                done.push(format!("word '{}' -> '{w}'", &t[a..b]));
                t.replace_range(a..b, &w);
            }
        }
    }
    (t, done.join("; "))
}

fn word_spans(t: &str) -> Vec<(usize, usize)> {
    let b = t.as_bytes();
    let mut out = vec![];
    let mut i = 0;
    while i < b.len() {
        if b[i].is_ascii_alphabetic() {
            let j = i + b[i..].iter().take_while(|c| c.is_ascii_alphanumeric() || **c == b'_').count();
            out.push((i, j));
            i = j;
        } else {
            i += 1;
        }
    }
    out
}

/// Scenes small enough to build inside a case: without a specimen, or with one of at most
/// this many grains (the inflation of `tests/scenes/cylinder_200.ron` takes ~0.2 s). The other
/// specimen scenes (1 200–8 000 grains) take seconds to minutes to prepare, so their mutants
/// go through the parse and every cross-field check (`Scene::check`, the specimen plan),
/// which is what `shearlab check` and `run` refuse on before any preparation starts.
const BUILD_SPECIMEN_UP_TO: usize = 300;

/// Grains a scene would create (particles, packings' counts; lattices and specimens as their
/// checks bound them), to keep a case within the watchdog: a mutant may legitimately ask for
/// up to `MAX_GRAINS` grains, which a run accepts but a fuzz case cannot afford.
fn affordable(scene: &Scene) -> bool {
    let f = &scene.file;
    if f.specimen.as_ref().is_some_and(|s| s.count > BUILD_SPECIMEN_UP_TO) {
        return false;
    }
    // A packing's count or lattice size is bounded by its check; here, by the text: a mutant
    // whose packings ask for more than 4 000 grains is checked, not built.
    let text = format!("{:?}", f.packings);
    numbers_after(&text, "count: ").iter().all(|&c| c <= 4000.0) && !text.contains("Lattice")
}

fn numbers_after(text: &str, key: &str) -> Vec<f64> {
    text.match_indices(key)
        .filter_map(|(at, _)| {
            let rest = &text[at + key.len()..];
            let end = rest.find(|c: char| !(c.is_ascii_digit() || c == '.' || c == 'e')).unwrap_or(rest.len());
            rest[..end].parse().ok()
        })
        .collect()
}

fn seed_files(dirs: &[&str]) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = dirs
        .iter()
        .flat_map(|d| std::fs::read_dir(root().join(d)).unwrap().map(|e| e.unwrap().path()))
        .filter(|p| p.extension().is_some_and(|e| e == "ron"))
        .collect();
    v.sort();
    v
}

#[test]
fn mutated_scenes_are_refused_or_built_never_a_panic_or_a_hang() {
    let seeds = seed_files(&["scenes", "tests/scenes"]);
    assert!(seeds.len() >= 20, "{} seed scenes", seeds.len());
    let dir = out_dir("scenes");
    let mut t = Tally::default();
    let (mut built, mut checked) = (0, 0);
    let cases = budget(300);
    let mut rng = Rng::new(16);
    for case in 0..cases {
        let seed = &seeds[case % seeds.len()];
        let (text, what) = mutate_text(&mut rng, &std::fs::read_to_string(seed).unwrap());
        let name = format!("scene_{case:04}_{}", seed.file_name().unwrap().to_string_lossy());
        let input = dir.join(&name);
        std::fs::write(&input, &text).unwrap();
        let label = format!("case {case} from {}: {what}", seed.file_name().unwrap().to_string_lossy());
        let path = input.clone();
        let outcome = guarded(move || -> Result<bool, String> {
            let scene = Scene::parse(&path, text).map_err(|e| e.to_string())?;
            if affordable(&scene) {
                scene.build(1).map_err(|e| e.to_string())?;
                Ok(true)
            } else {
                scene.check().map_err(|e| e.to_string())?;
                scene.specimen_plan().map_err(|e| e.to_string())?;
                Ok(false)
            }
        });
        if let Ok(Ok(b)) = &outcome {
            if *b { built += 1 } else { checked += 1 }
        }
        let outcome = outcome.map(|r| r.map(|_| ()));
        if outcome.as_ref().is_ok_and(|r| r.is_ok()) || outcome.is_err() {
            // Keep the accepted and the failing inputs; drop the refused ones.
        } else {
            let _ = std::fs::remove_file(&input);
        }
        tally(&mut t, &label, &input, outcome);
    }
    eprintln!("fuzz scenes: {built} accepted mutants built, {checked} checked only (specimen or packing too large to build here)");
    t.assert_clean("scenes");
    // The mutations must mostly be caught: a fuzzer whose mutants all pass tests nothing.
    assert!(t.refused > cases / 2, "only {} of {cases} mutants refused", t.refused);
}

/// `scenes/dense_box.ron` with `count` grains, built and stepped `steps` steps (contacts with
/// grains and walls in its state).
fn small_box(count: usize, steps: u64) -> shearlab::dem::Simulation {
    let path = root().join("scenes/dense_box.ron");
    let text = std::fs::read_to_string(&path).unwrap().replace("count: 1000", &format!("count: {count}"));
    let mut sim = Scene::parse(&path, text).unwrap().build(1).unwrap();
    sim.run_steps(steps).unwrap();
    sim
}

/// Seed states: a small walled packing with grain and wall contacts; the same with bonds
/// between touching neighbours; the Fig 4.5 tangential pair with its contact probes.
fn seed_states() -> Vec<(&'static str, shearlab::dem::SimState)> {
    let walled = small_box(60, 40).state;
    let mut bonded = walled.clone();
    let params = shearlab::dem::bonds::BondParams { material: shearlab::dem::laws::bond::BondMaterial::table_5_1(), damping_ratio: 0.02 };
    let made = bonded.bonds.create_within_gap(&bonded.particles.clone(), params, 0.2 * 0.15e-3, 0.0, |_, _| true);
    assert!(made > 10, "{made} bonds in the seed state");
    let mut probes = Scene::load(&root().join("scenes/fig4_5_tangential.ron")).unwrap().build(1).unwrap();
    probes.run_steps(50).unwrap();
    assert!(!walled.pairs.is_empty() && !walled.wall_contacts.is_empty() && !probes.state.probes.is_empty());
    vec![("walled", walled), ("bonded", bonded), ("probes", probes.state)]
}

/// Every leaf of `v` as a JSON pointer, with whether it is a number; and every array.
fn leaves(v: &serde_json::Value, at: String, out: &mut Vec<(String, bool)>, arrays: &mut Vec<String>) {
    match v {
        serde_json::Value::Object(m) => m.iter().for_each(|(k, x)| leaves(x, format!("{at}/{k}"), out, arrays)),
        serde_json::Value::Array(a) => {
            arrays.push(at.clone());
            a.iter().enumerate().for_each(|(k, x)| leaves(x, format!("{at}/{k}"), out, arrays))
        }
        other => out.push((at, other.is_number())),
    }
}

/// Structured damage to a state's JSON: a number replaced (negative, huge, an index 99 or far
/// out of range, zero), an array shortened or emptied, a value nulled or made a string, a key
/// removed; then, one time in four, a text mutation on top (a flipped byte, a cut).
fn mutate_state(rng: &mut Rng, good: &serde_json::Value) -> (String, String) {
    let mut v = good.clone();
    let (mut all, mut arrays) = (vec![], vec![]);
    leaves(&v, String::new(), &mut all, &mut arrays);
    let numbers: Vec<&String> = all.iter().filter(|l| l.1).map(|l| &l.0).collect();
    let mut done = vec![];
    for _ in 0..1 + rng.next_u64() % 2 {
        match rng.next_u64() % 6 {
            0..=2 => {
                let at = pick(rng, &numbers);
                let value = pick(rng, &[-1.0, 99.0, 1e6, 1e308, 0.0, -1e-3, 4294967295.0, 65535.0, 1e-300]).to_owned();
                // An earlier mutation of this case may have removed the leaf.
                if let Some(x) = v.pointer_mut(at) {
                    done.push(format!("{at} = {value}"));
                    *x = serde_json::json!(value);
                }
            }
            3 => {
                let at = pick(rng, &arrays);
                if let Some(a) = v.pointer_mut(at).and_then(|x| x.as_array_mut()) {
                    if rng.next_u64() % 4 == 0 {
                        a.clear();
                        done.push(format!("{at} emptied"));
                    } else {
                        a.pop();
                        done.push(format!("{at} one short"));
                    }
                }
            }
            4 => {
                let at = &pick(rng, &all).0;
                let value = if rng.next_u64() % 2 == 0 { serde_json::Value::Null } else { serde_json::json!("x") };
                if let Some(x) = v.pointer_mut(at) {
                    done.push(format!("{at} = {value}"));
                    *x = value;
                }
            }
            _ => {
                let at = &pick(rng, &all).0;
                let (parent, key) = at.rsplit_once('/').unwrap();
                if let Some(m) = v.pointer_mut(parent).and_then(|x| x.as_object_mut()) {
                    m.remove(key);
                    done.push(format!("{at} removed"));
                }
            }
        }
    }
    let text = serde_json::to_string(&v).unwrap();
    if rng.next_u64() % 4 == 0 {
        let (t, what) = mutate_text(rng, &text);
        done.push(what);
        return (t, done.join("; "));
    }
    (text, done.join("; "))
}

#[test]
fn mutated_saved_states_are_refused_or_analysed_never_a_panic_or_a_hang() {
    use shearlab::io::run_files::{state_file, write_state};
    use shearlab::io::study_files::{load_state, run_field};
    let mut t = Tally::default();
    let (mut as_current, mut as_reference) = (0, 0);
    let cases = budget(240);
    let mut rng = Rng::new(1616);
    let seeds = seed_states();
    for case in 0..cases {
        let (name, good) = &seeds[case % seeds.len()];
        // The good state at step 0 (the reference), the mutant at step 1; every other case swaps
        // them, so the mutant is read as either.
        let dir = out_dir(&format!("state_{case:04}_{name}"));
        let mut reference = good.clone();
        reference.step = 0;
        write_state(&dir, &reference).unwrap();
        let mut current = good.clone();
        current.step = 1;
        let good_json = serde_json::to_value(&current).unwrap();
        let (text, what) = mutate_state(&mut rng, &good_json);
        std::fs::write(state_file(&dir, 1), &text).unwrap();
        let swap = case % 2 == 1;
        if swap {
            std::fs::rename(state_file(&dir, 0), dir.join("states/good.json")).unwrap();
            std::fs::rename(state_file(&dir, 1), state_file(&dir, 0)).unwrap();
            std::fs::rename(dir.join("states/good.json"), state_file(&dir, 1)).unwrap();
        }
        let (mutant_step, other_step) = if swap { (0, 1) } else { (1, 0) };
        let label = format!("case {case} from the {name} state (read as the {}): {what}", if swap { "reference" } else { "current state" });
        let d = dir.clone();
        let outcome = guarded(move || -> Result<(), String> {
            // What `shearlab homogenise`, `band` and a resumed run do with it.
            let mutant = load_state(&d, mutant_step).map_err(|e| e.to_string())?;
            let other = load_state(&d, other_step).unwrap();
            let (r, c) = if swap { (&mutant, &other) } else { (&other, &mutant) };
            run_field(&d, &[c.step], 2.5, Some(r.step)).map_err(|e| e.to_string())?;
            let (material, plane_strain) = shearlab::analysis::specimen_band::specimen_of(r, c);
            let _ = shearlab::analysis::specimen_band::analyse_specimen_band(
                r,
                c,
                material,
                plane_strain,
                shearlab::analysis::specimen_band::BandScore::Auto,
                2.0,
            );
            let mut sim = shearlab::dem::Simulation::new(mutant, 1).map_err(|e| e.to_string())?;
            let _ = sim.run_steps(3);
            Ok(())
        });
        if outcome.as_ref().is_ok_and(|r| r.is_ok()) {
            if swap { as_reference += 1 } else { as_current += 1 }
        }
        let keep = !matches!(outcome, Ok(Err(_)));
        tally(&mut t, &label, &state_file(&dir, mutant_step), outcome);
        if !keep {
            let _ = std::fs::remove_dir_all(&dir);
        }
    }
    // Not a damaged file but the wrong one: a valid state of another specimen (one grain fewer,
    // its contacts with that grain dropped) paired with the reference, either way round.
    for swap in [false, true] {
        let dir = out_dir(&format!("state_other_specimen_{swap}"));
        let mut other = seeds[0].1.clone();
        let last = other.particles.len() - 1;
        let p = &mut other.particles;
        for v in [&mut p.position, &mut p.velocity, &mut p.angular_velocity, &mut p.rotation, &mut p.force, &mut p.torque] {
            v.pop();
        }
        p.orientation.pop();
        p.radius.pop();
        p.mass.pop();
        p.inertia.pop();
        p.material.pop();
        p.motion.pop();
        p.dissipated.pop();
        other.pairs.retain(|c| c.j as usize != last);
        other.wall_contacts.retain(|c| c.grain as usize != last);
        shearlab::dem::sim::validate_state(&other).unwrap();
        let (mut a, mut b) = (seeds[0].1.clone(), other);
        if swap {
            std::mem::swap(&mut a, &mut b);
        }
        a.step = 0;
        b.step = 1;
        write_state(&dir, &a).unwrap();
        write_state(&dir, &b).unwrap();
        let d = dir.clone();
        let outcome = guarded(move || -> Result<(), String> {
            let (r, c) = (load_state(&d, 0).unwrap(), load_state(&d, 1).unwrap());
            run_field(&d, &[1], 2.5, Some(0)).map_err(|e| e.to_string())?;
            let (material, plane_strain) = shearlab::analysis::specimen_band::specimen_of(&r, &c);
            shearlab::analysis::specimen_band::analyse_specimen_band(
                &r,
                &c,
                material,
                plane_strain,
                shearlab::analysis::specimen_band::BandScore::Auto,
                2.0,
            )
            .map(|_| ())
        });
        tally(
            &mut t,
            &format!("a state of another specimen (one grain fewer) as the {}", if swap { "reference" } else { "current state" }),
            &dir,
            outcome,
        );
    }
    eprintln!("fuzz states: accepted mutants analysed as the current state {as_current}, as the reference {as_reference}");
    t.assert_clean("states");
    assert!(t.refused > cases / 3, "only {} of {cases} mutants refused", t.refused);
}

/// One run of `tests/scenes/cylinder_200.ron` (every stage, every experiment output, ~1 s):
/// the run folder whose files the readers below take.
fn run_folder() -> PathBuf {
    let scene = Scene::load(&root().join("tests/scenes/cylinder_200.ron")).unwrap();
    let dir = out_dir("run_seed");
    let s = shearlab::app::runner::run_scene(&scene, &dir, 1, false).unwrap();
    assert_eq!(s.status, "completed", "{:?}", s.error);
    dir
}

/// Every reader of a run folder's own files: `summary.json` (the folder check before a run),
/// `experiment.json` (the reference step of `homogenise`, `band`, `study`), `experiment.csv`
/// (the lab's replay plots) and `band.json` (the band of `study` and the field maps).
fn read_run_folder(dir: &Path) -> Result<(), String> {
    let mut errors = vec![];
    let mut note = |r: Result<(), String>| {
        if let Err(e) = r {
            errors.push(e);
        }
    };
    note(shearlab::io::run_files::previous_run_outputs(dir).map(|_| ()).map_err(|e| e.to_string()));
    // The folder check refuses a folder holding a run, damaged or not: only that it ends counts.
    let _ = shearlab::io::run_files::claim_run_dir(dir, false);
    note(shearlab::io::experiment_files::ExperimentSummary::read(dir).map(|_| ()));
    note(shearlab::io::study_files::reference_step(dir, None).map(|_| ()).map_err(|e| e.to_string()));
    note(shearlab::io::experiment_files::read_experiment_rows(dir).map(|_| ()));
    note(shearlab::io::study_files::read_band(&dir.join("band.json")).map(|_| ()).map_err(|e| e.to_string()));
    if errors.is_empty() { Ok(()) } else { Err(errors.join("; ")) }
}

#[test]
fn mutated_run_folder_files_grading_curves_and_recordings_never_panic_or_hang() {
    let seed = run_folder();
    // 200 grains find no band (experiment.json says why): band.json in both forms the reader
    // takes, the plain slab and the detector's report with half-maximum edges, alternately.
    let bands = [
        r#"{"normal": [0.6, 0.0, 0.8], "offset": 1.5e-3, "width": 5e-4}"#,
        r#"{"normal": [0.6, 0.0, 0.8], "offset_m": 1.5e-3, "width": {"lower_m": -2.5e-4, "upper_m": 2.5e-4, "fwhm_d50": 1.8}}"#,
    ];
    let files = ["summary.json", "experiment.json", "experiment.csv", "band.json"];
    std::fs::write(seed.join("band.json"), bands[0]).unwrap();
    for f in files {
        assert!(seed.join(f).is_file(), "the seed run wrote no {f}");
    }
    // The untouched folder reads back.
    read_run_folder(&seed).unwrap();

    let mut t = Tally::default();
    let mut rng = Rng::new(7);
    let cases = budget(160);
    for case in 0..cases {
        let file = files[case % files.len()];
        let dir = out_dir(&format!("run_{case:04}"));
        std::fs::write(seed.join("band.json"), bands[(case / files.len()) % 2]).unwrap();
        for f in files {
            std::fs::copy(seed.join(f), dir.join(f)).unwrap();
        }
        let good = std::fs::read_to_string(seed.join(file)).unwrap();
        let (text, what) = match serde_json::from_str::<serde_json::Value>(&good) {
            Ok(v) if rng.next_u64() % 2 == 0 => mutate_state(&mut rng, &v),
            _ => mutate_text(&mut rng, &good),
        };
        std::fs::write(dir.join(file), &text).unwrap();
        let d = dir.clone();
        let outcome = guarded(move || read_run_folder(&d));
        let keep = outcome.is_err();
        tally(&mut t, &format!("case {case}, {file}: {what}"), &dir.join(file), outcome);
        if !keep {
            let _ = std::fs::remove_dir_all(&dir);
        }
    }
    t.assert_clean("run folder files");

    // Grading curves: the shipped Hostun CSV, mutated, parsed, clipped to the thesis's
    // diameters and sampled as a specimen would be.
    let hostun = std::fs::read_to_string(root().join("assets/grading/hostun.csv")).unwrap();
    let dir = out_dir("grading");
    let mut t = Tally::default();
    for case in 0..budget(200) {
        let (text, what) = mutate_text(&mut rng, &hostun);
        let input = dir.join(format!("grading_{case:04}.csv"));
        let outcome = guarded({
            let text = text.clone();
            move || -> Result<(), String> {
                use shearlab::prep::grading::{Grading, THESIS_D_MAX, THESIS_D_MIN};
                let g = Grading::parse_csv(&text).map_err(|e| e.to_string())?;
                let c = g.clipped(THESIS_D_MIN, THESIS_D_MAX).map_err(|e| e.to_string())?;
                let radii = c.sample_radii(100, &mut Rng::new(1));
                assert!(radii.iter().all(|r| r.is_finite() && *r > 0.0), "sampled radii {radii:?}");
                Ok(())
            }
        });
        if outcome.is_err() {
            std::fs::write(&input, &text).unwrap();
        }
        tally(&mut t, &format!("case {case}: {what}"), &input, outcome);
    }
    t.assert_clean("grading curves");

    // Recordings: a short one of hertz_impact, with bytes flipped, cut, junk appended, or
    // written twice over. Decoding must end in contents or an error.
    let dir = out_dir("recording");
    let scene = Scene::load(&root().join("scenes/hertz_impact.ron")).unwrap();
    let rrd = dir.join("run.rrd");
    let mut app = shearlab::app::runner::headless_app(&scene, &dir.join("run"), 1, false).unwrap();
    let options = shearlab::app::recording::RecordingOptions {
        sink: shearlab::app::recording::Sink::File(rrd.clone()),
        every: 10,
        contact_every: 2,
        color_by: shearlab::app::recording::ColorBy::Speed,
    };
    shearlab::app::recording::attach(&mut app, &scene, options).unwrap();
    shearlab::app::runner::run_to_end(app, &dir.join("run")).unwrap();
    let good = std::fs::read(&rrd).unwrap();
    let mut t = Tally::default();
    let mut accepted: BTreeMap<&str, usize> = BTreeMap::new();
    for case in 0..budget(60) {
        let mut bytes = good.clone();
        let n = bytes.len();
        let kind = ["flipped bytes", "cut short", "junk appended", "written twice", "bytes inserted"][case % 5];
        match case % 5 {
            0 => {
                for _ in 0..1 + rng.next_u64() % 64 {
                    let at = (rng.next_u64() % n as u64) as usize;
                    bytes[at] ^= 1 << (rng.next_u64() % 8);
                }
            }
            1 => bytes.truncate((rng.next_u64() % n as u64) as usize),
            2 => bytes.extend((0..1 + rng.next_u64() % 256).map(|_| rng.next_u64() as u8)),
            3 => bytes.extend_from_slice(&good),
            _ => {
                let at = (rng.next_u64() % n as u64) as usize;
                let junk: Vec<u8> = (0..1 + rng.next_u64() % 32).map(|_| rng.next_u64() as u8).collect();
                bytes.splice(at..at, junk);
            }
        }
        let input = dir.join(format!("case_{case:03}.rrd"));
        std::fs::write(&input, &bytes).unwrap();
        let path = input.clone();
        let outcome = guarded(move || shearlab::app::recording::read_recording(&path).map(|_| ()).map_err(|e| e.to_string()));
        if outcome.as_ref().is_ok_and(|r| r.is_ok()) {
            *accepted.entry(kind).or_default() += 1;
        }
        tally(&mut t, &format!("case {case}: {kind}"), &input, outcome);
    }
    eprintln!("fuzz recordings: damaged files decoded without an error, by kind: {accepted:?}");
    t.assert_clean("recordings");
}

/// A run folder with a checkpoint: `tests/scenes/cylinder_200.ron` stopped by its interrupt flag
/// in the loading stage (after step 300 of 765), as Ctrl-C stops a run.
fn interrupted_run_folder() -> PathBuf {
    use shearlab::app::runner::{DemControl, DemStatus, checkpoint_every, finish_plugins, headless_app};
    use shearlab::io::checkpoint::CheckpointEvery;
    let scene = Scene::load(&root().join("tests/scenes/cylinder_200.ron")).unwrap();
    let dir = out_dir("checkpoint_seed");
    let mut app = headless_app(&scene, &dir, 1, false).unwrap();
    checkpoint_every(&mut app, Some(CheckpointEvery::Steps(200)));
    shearlab::app::runner::save_states(&mut app, &dir, 2);
    let flag: &'static std::sync::atomic::AtomicBool = Box::leak(Box::new(std::sync::atomic::AtomicBool::new(false)));
    app.world_mut().resource_mut::<DemControl>().interrupt = Some(flag);
    finish_plugins(&mut app);
    while !app.world().resource::<DemStatus>().finished {
        app.update();
        if app.world().resource::<DemStatus>().step > 300 {
            flag.store(true, std::sync::atomic::Ordering::SeqCst);
        }
    }
    let status = app.world().resource::<DemStatus>();
    assert!(status.interrupted.is_some(), "the seed run was not interrupted: {:?}", status.error);
    dir
}

fn copy_folder(from: &Path, to: &Path) {
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        if e.file_type().unwrap().is_dir() {
            std::fs::create_dir_all(to.join(e.file_name())).unwrap();
            copy_folder(&e.path(), &to.join(e.file_name()));
        } else {
            std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
        }
    }
}

#[test]
fn mutated_checkpoints_are_refused_or_resumed_never_a_panic_or_a_hang() {
    // `shearlab resume` reads checkpoint.json, the streams it names and the reference state:
    // a mutated checkpoint must be refused, or resume and run to its end (completed or failed
    // with a message), never panic or hang.
    let seed = interrupted_run_folder();
    let good: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(seed.join("checkpoint.json")).unwrap()).unwrap();
    let mut t = Tally::default();
    let mut rng = Rng::new(11);
    let cases = budget(60);
    let mut completed = 0;
    for case in 0..cases {
        let dir = out_dir(&format!("checkpoint_{case:04}"));
        copy_folder(&seed, &dir);
        let (text, what) =
            if case == 0 { (serde_json::to_string(&good).unwrap(), "unchanged".to_string()) } else { mutate_state(&mut rng, &good) };
        std::fs::write(dir.join("checkpoint.json"), &text).unwrap();
        let d = dir.clone();
        let outcome = guarded(move || -> Result<(), String> {
            let (app, _) = shearlab::app::runner::resume_app(&d, None, false).map_err(|e| e.to_string())?;
            let s = shearlab::app::runner::run_to_end(app, &d).map_err(|e| e.to_string())?;
            match s.error {
                Some(e) => Err(e),
                None => Ok(()),
            }
        });
        if case == 0 {
            assert!(matches!(outcome, Ok(Ok(()))), "the unchanged checkpoint does not resume: {outcome:?}");
        }
        completed += usize::from(matches!(outcome, Ok(Ok(()))));
        let keep = outcome.is_err();
        tally(&mut t, &format!("case {case}: {what}"), &dir.join("checkpoint.json"), outcome);
        if !keep {
            let _ = std::fs::remove_dir_all(&dir);
        }
    }
    eprintln!("fuzz checkpoints: {completed} resumed to completion");
    // Whole numbers where the runner indexes or loops: the random mutants above put floats
    // there, which the parser refuses before any check. Each must be refused, naming its field.
    let n = good["state"]["particles"]["radius"].as_array().unwrap().len();
    for (at, value, field) in [
        ("/experiment/experiment/current", serde_json::json!(99), "experiment.current"),
        ("/experiment/experiment/load/top/0", serde_json::json!(n + 5), "experiment.load"),
        ("/experiment/experiment/load/rotation0", serde_json::json!([]), "experiment.load.rotation0"),
        ("/experiment/experiment/members", serde_json::json!([true]), "experiment.members"),
        ("/experiment/experiment/plan/specimen_material", serde_json::json!(7), "specimen_material"),
        ("/clock/output_interval", serde_json::json!(0.0), "clock.output_interval"),
        ("/every", serde_json::json!({"Steps": 0}), "every"),
        ("/outputs/traced", serde_json::json!([n]), "outputs.traced"),
    ] {
        let mut v = good.clone();
        *v.pointer_mut(at).unwrap_or_else(|| panic!("the seed checkpoint has no {at}")) = value;
        let dir = out_dir("checkpoint_targeted");
        copy_folder(&seed, &dir);
        std::fs::write(dir.join("checkpoint.json"), serde_json::to_string(&v).unwrap()).unwrap();
        let d = dir.clone();
        let outcome = guarded(move || shearlab::app::runner::resume_app(&d, None, false).map(|_| ()).map_err(|e| e.to_string()));
        match outcome {
            Ok(Err(e)) => assert!(e.contains(field), "{at}: the error does not name {field}: {e}"),
            other => panic!("{at}: not refused: {other:?}"),
        }
        // A refused resume leaves the folder as the interrupted run left it: no stream cut.
        for f in ["timeseries.csv", "experiment.csv"] {
            assert!(std::fs::read(dir.join(f)).ok() == std::fs::read(seed.join(f)).ok(), "{at}: the refused resume changed {f}");
        }
    }
    t.assert_clean("checkpoints");
    assert!(t.refused > cases / 3, "only {} of {cases} mutants refused", t.refused);
}

#[test]
fn mutated_lammps_data_files_are_refused_or_stepped_never_a_panic_or_a_hang() {
    // The peers' data file cut to its first 60 atoms (header count and Velocities kept
    // consistent), then mutated as the scenes are: numbers replaced by the special values,
    // words and lines dropped or repeated. An accepted mutant becomes a periodic state and takes
    // a few steps (a malformed box must be refused by the state check, not crash the grid).
    let full = std::fs::read_to_string(root().join("assets/peer_start_1000.data")).unwrap();
    let mut seed = String::new();
    let mut in_section = false;
    for line in full.lines() {
        let l = line.trim();
        if l == "Atoms" || l == "Velocities" {
            in_section = true;
        } else if in_section && !l.is_empty() && l.split_whitespace().next().unwrap().parse::<usize>().unwrap() > 60 {
            continue;
        }
        seed.push_str(&line.replace("1000 atoms", "60 atoms"));
        seed.push('\n');
    }
    let dir = out_dir("lammps_data");
    let mut t = Tally::default();
    let cases = budget(120);
    let mut rng = Rng::new(17);
    let mut stepped = 0;
    for case in 0..cases {
        let (text, what) = mutate_text(&mut rng, &seed);
        let input = dir.join(format!("data_{case:04}.data"));
        std::fs::write(&input, &text).unwrap();
        let path = input.clone();
        let outcome = guarded(move || -> Result<bool, String> {
            let data = shearlab::io::lammps_data::LammpsData::parse(&path, &text).map_err(|e| e.to_string())?;
            let st = data.to_state(vec![hertz(), hertz()], 1e-8, 1e-5, [true; 3], 1);
            let mut sim = shearlab::dem::Simulation::new(st, 1).map_err(|e| e.to_string())?;
            sim.run_steps(5).map_err(|e| e.to_string())?;
            Ok(true)
        });
        if matches!(outcome, Ok(Ok(true))) {
            stepped += 1;
        }
        let outcome = outcome.map(|r| r.map(|_| ()));
        if matches!(outcome, Ok(Err(_))) {
            let _ = std::fs::remove_file(&input);
        }
        tally(&mut t, &format!("case {case}: {what}"), &input, outcome);
    }
    eprintln!("fuzz lammps data: {stepped} accepted mutants stepped");
    t.assert_clean("lammps data");
    assert!(t.refused > cases / 4 && stepped > 0, "{} refused, {stepped} stepped of {cases}", t.refused);
}

fn hertz() -> shearlab::dem::Material {
    shearlab::dem::Material::elastic("grain", 2500.0, 1e8, 0.3)
}
