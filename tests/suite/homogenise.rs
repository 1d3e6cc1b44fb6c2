//! The REV field study end to end: a run saves its states, the study reads them back and
//! computes one REV per grain.

use std::path::PathBuf;

use shearlab::dem::SimState;
use shearlab::homogenisation::{d50, rev_field};
use shearlab::runner::{headless_app, run_to_end, save_states, state_file};
use shearlab::scene::Scene;

#[test]
fn saved_states_feed_the_rev_field() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let scene = Scene::load(&root.join("scenes/dense_box.ron")).unwrap();
    let out = root.join("target/test-out/homogenise");
    let _ = std::fs::remove_dir_all(&out);
    let mut app = headless_app(&scene, &out, 1, false).unwrap();
    save_states(&mut app, &out, 50);
    let summary = run_to_end(app, &out).unwrap();
    let load = |step: u64| -> SimState { serde_json::from_str(&std::fs::read_to_string(state_file(&out, step)).unwrap()).unwrap() };
    let (reference, last) = (load(0), load(summary.steps));
    assert_eq!(last.step, summary.steps);
    let d_r = 3.0 * d50(&reference);
    // Against itself the reference has no deformation at all.
    for r in rev_field(&reference, &reference, d_r) {
        assert!(r.error.is_empty(), "grain {}: {}", r.id, r.error);
        assert!(r.strain == 0.0 && r.rotation == 0.0 && r.curvature == 0.0 && r.microrotation == 0.0, "{r:?}");
        assert!(r.cauchy > 0.0, "grain {}: a pre-stressed packing carries stress", r.id);
    }
    // At the end: one row per grain, finite norms, the packing has relaxed and moved.
    let rows = rev_field(&reference, &last, d_r);
    assert_eq!(rows.len(), summary.particles);
    assert!(rows.iter().all(|r| r.strain.is_finite() && r.couple.is_finite() && r.members >= 4));
    assert!(rows.iter().any(|r| r.strain > 0.0));
}
