//! Golden hashes: the outputs of two short runs, hashed (FNV-1a 64,
//! `shearlab::io::scene::text_hash`) and compared with `tests/golden/hashes.txt`, so that any
//! change to the physics, the integrator, the preparation or the output format shows up as a
//! failing test instead of slightly different numbers. The runs are bitwise deterministic (1
//! or 2 threads, debug or release: no fast-math in Rust, and the pair loop's chunking is fixed).
//!
//! A change meant to move the numbers updates the file on purpose:
//! `SHEARLAB_UPDATE_GOLDEN=1 cargo test --test suite golden` rewrites it and says so; commit it
//! with the reason.

use std::path::PathBuf;

use shearlab::app::runner::run_scene;
use shearlab::io::scene::{Scene, text_hash};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

const GOLDEN: &str = "tests/golden/hashes.txt";

/// The runs: `scenes/dense_box.ron` cut to 200 grains and 40 µs (Hertz–Mindlin with Tsuji
/// damping, walls, neighbour rebuilds; ~0.1 s), and `tests/scenes/cylinder_200.ron`
/// (preparation by inflation, relaxation, loading, the experiment's rows; ~1 s).
fn runs() -> Vec<(String, String)> {
    let dense = root().join("scenes/dense_box.ron");
    let text = std::fs::read_to_string(&dense).unwrap().replace("count: 1000", "count: 200").replace("duration: 2e-4", "duration: 4e-5");
    assert!(text.contains("count: 200") && text.contains("duration: 4e-5"), "dense_box.ron changed: update the edit here");
    let mut out = vec![];
    for (tag, scene, files) in [
        ("dense_box_200", Scene::parse(&dense, text).unwrap(), &["timeseries.csv"][..]),
        ("cylinder_200", Scene::load(&root().join("tests/scenes/cylinder_200.ron")).unwrap(), &["timeseries.csv", "experiment.csv"][..]),
    ] {
        let dir = root().join("target/test-out/golden").join(tag);
        let _ = std::fs::remove_dir_all(&dir);
        let s = run_scene(&scene, &dir, 1, false).unwrap();
        assert_eq!(s.status, "completed", "{tag}: {:?}", s.error);
        for f in files {
            let text = std::fs::read_to_string(dir.join(f)).unwrap();
            out.push((format!("{tag}/{f}"), text_hash(&text)));
        }
    }
    out
}

#[test]
fn short_runs_reproduce_their_golden_hashes() {
    let got = runs();
    let path = root().join(GOLDEN);
    if std::env::var_os("SHEARLAB_UPDATE_GOLDEN").is_some() {
        let mut text = String::from(
            "# FNV-1a 64 hashes of short runs' outputs (tests/suite/golden.rs). A change that moves the\n\
             # numbers on purpose rewrites this file: SHEARLAB_UPDATE_GOLDEN=1 cargo test --test suite golden\n",
        );
        for (name, hash) in &got {
            text.push_str(&format!("{name} {hash}\n"));
        }
        std::fs::write(&path, text).unwrap();
        eprintln!("SHEARLAB_UPDATE_GOLDEN: rewrote {} with {} hashes", path.display(), got.len());
        return;
    }
    let stored = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let stored: Vec<(String, String)> = stored
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .map(|l| {
            let (a, b) = l.split_once(' ').unwrap_or_else(|| panic!("{}: bad line {l}", path.display()));
            (a.to_string(), b.trim().to_string())
        })
        .collect();
    let changed: Vec<String> = got
        .iter()
        .filter(|g| !stored.contains(g))
        .map(|(name, hash)| {
            let was = stored.iter().find(|s| &s.0 == name).map_or("none", |s| s.1.as_str());
            format!("{name}: {hash} (stored: {was}; the run is in target/test-out/golden)")
        })
        .collect();
    assert!(
        changed.is_empty() && stored.len() == got.len(),
        "outputs changed:\n  {}\nIf the change is meant, rewrite {GOLDEN} with SHEARLAB_UPDATE_GOLDEN=1 and say why in the commit",
        changed.join("\n  ")
    );
}
