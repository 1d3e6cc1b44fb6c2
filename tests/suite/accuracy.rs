//! `shearlab accuracy --suite impact` (issue #14's first suite): the sweep's figures are the
//! ones the verification case promises, the step error falls at velocity Verlet's order, the
//! guard stops the step beyond the stability limit, and the linear law's error floor is its
//! closed form.

use shearlab::app::accuracy::{ImpactMethod, ImpactRow, analytic, impact_suite, write_impact_suite};

fn of(rows: &[ImpactRow], m: ImpactMethod, n: f64) -> &ImpactRow {
    rows.iter().find(|r| r.method == m && r.steps_per_contact == n).expect("row")
}

#[test]
fn impact_sweep_converges_at_second_order_and_fails_beyond_the_limit() {
    let steps = [1.5, 20.0, 40.0, 50.0, 100.0, 200.0];
    let rows = impact_suite(&steps).unwrap();
    let elastic = |n| of(&rows, ImpactMethod::HertzElastic, n);
    // CO-T1's tolerances hold from N = t_c/Δt ≥ 50 (cases.toml: F_max, t_c 1e-3; rebound 1e-4).
    for n in [50.0, 100.0, 200.0] {
        let r = elastic(n);
        assert!(r.duration_error < 1e-3 && r.peak_force_error < 1e-3 && r.rebound_error < 1e-4, "{r:?}");
    }
    // Velocity Verlet is second order: halving Δt from N = 20 to 40 divides the duration error
    // by 2^p with p = 2; the next order's share at Δt = t_c/20 is O(Δt/t_c) = 5 %, and the
    // interpolated contact ends add their own O(Δt²) terms, so p within [1.5, 2.5].
    let p = (elastic(20.0).duration_error / elastic(40.0).duration_error).log2();
    assert!((1.5..=2.5).contains(&p), "order {p}: {:?} {:?}", elastic(20.0), elastic(40.0));
    // Beyond the limit 2/ω_max at the contact's stiffest point (N = 1.5: Δt = 1.34 × it) the
    // explicit schemes blow up and the energy guard stops them with its message.
    for m in [ImpactMethod::HertzElastic, ImpactMethod::HertzExplicitDashpot] {
        let r = of(&rows, m, 1.5);
        assert!(r.dt_over_limit > 1.0, "{r:?}");
        assert!(r.failed.as_deref().is_some_and(|e| e.contains("energy grows")), "{r:?}");
        assert!(r.duration_error.is_nan(), "a failed row carries no error");
    }
    // Both dashpot schemes realise the target e = 0.5 at the scenes' resolution: within 1 %
    // from N = 50 (the explicit one is second order, the implicit one first: measured 6e-3 and
    // 4e-3 at N = 50, 1.7e-3 and 6e-4 at N = 200).
    for m in [ImpactMethod::HertzExplicitDashpot, ImpactMethod::HertzImplicitDashpot] {
        for n in [50.0, 100.0, 200.0] {
            let r = of(&rows, m, n);
            assert!(r.rebound_error < 1e-2 && (r.restitution - 0.5).abs() < 5e-3, "{r:?}");
        }
    }
    // The linear law with the Hertz duration: k = m*(π/t_c)², so F_max = v √(k m*) = π m* v/t_c;
    // its peak-force error against Hertz is that model error, which no step removes: the rows
    // at N ≥ 100 equal it within the step's own 1e-4.
    let h = analytic();
    let m_star = 0.5 * 2800.0 * 4.0 / 3.0 * std::f64::consts::PI * 0.01f64.powi(3);
    let floor = (std::f64::consts::PI * m_star * 20.0 / h.duration / h.peak_force - 1.0).abs();
    for n in [100.0, 200.0] {
        let r = of(&rows, ImpactMethod::LinearMatched, n);
        assert!((r.peak_force_error - floor).abs() < 1e-4, "floor {floor}: {r:?}");
        assert!(r.duration_error < 1e-3, "matched duration: {r:?}");
    }
    // The files: CSV rows for every point and both charts.
    let out = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("target/test-out/accuracy");
    let files = write_impact_suite(&out, &rows).unwrap();
    assert_eq!(files, ["accuracy_impact.csv", "accuracy_impact_cost.png", "accuracy_impact_step.png"]);
    let csv = std::fs::read_to_string(out.join("accuracy_impact.csv")).unwrap();
    assert_eq!(csv.lines().count(), rows.len() + 1);
    assert!(csv.lines().skip(1).all(|l| l.split(',').count() == 11), "{csv}");
}

#[test]
fn the_verlet_skin_changes_the_cost_not_the_result() {
    // issue #14: the skin decides which pairs are candidates, never which touch, so the dense
    // confined packing (z ≈ 6, e = 0.5, half its network limit) ends bit for bit the same at
    // every skin from 0.02 to 1 r₀; a larger skin rebuilds less often over more candidates.
    let rows = shearlab::app::accuracy::skin_suite(200, 1000).unwrap();
    for r in &rows {
        eprintln!(
            "skin {} r0: {} rebuilds, {} candidates, {:.3e} s/step",
            r.skin_over_radius, r.rebuilds, r.candidates, r.seconds_per_step
        );
        assert!(r.same_result, "skin {} r0 changed the result", r.skin_over_radius);
    }
    for w in rows.windows(2) {
        assert!(w[1].rebuilds <= w[0].rebuilds && w[1].candidates >= w[0].candidates, "{:?} then {:?}", w[0], w[1]);
    }
    assert!(rows[0].rebuilds > 2 * rows.last().unwrap().rebuilds, "the thin skin must rebuild more: {rows:?}");
}

/// A small plane-strain specimen of the reduced biaxial scene (a quarter of its section, 360
/// grains), prepared briefly and loaded to 0.5 % axial strain: seconds, not minutes.
fn small_biaxial() -> shearlab::io::scene::Scene {
    let path = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scenes/biaxial_unbonded_small.ron");
    let text = std::fs::read_to_string(&path)
        .unwrap()
        .replace("PlaneStrain(width: 4.7, height: 9.4, depth: 1.2)", "PlaneStrain(width: 2.4, height: 4.8, depth: 1.2)")
        .replace("count: 1400", "count: 360");
    let a = text.find("    stages: [").unwrap();
    let b = a + text[a..].find("\n    ],").unwrap() + "\n    ],".len();
    let mut text = text;
    text.replace_range(
        a..b,
        "    stages: [Relax(damping: 50, energy_ratio: 1e-3, max_duration: 2, pressure: 0.1), \
         Confine(pressure: 0.1, damping: 2.0, tolerance: 2e-3, max_duration: 3, frictionless: true), \
         Load(strain_rate: 0.0016, until_strain: 0.005)],",
    );
    shearlab::io::scene::Scene::parse(&path, text).unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn mass_scaling_is_the_strain_rate_in_disguise_and_the_scene_protocol_loads_as_the_scene_runs() {
    use shearlab::app::accuracy_biaxial::biaxial_suite;
    use shearlab::app::runner::{DemSimulation, DemStatus, finish_plugins, headless_app};
    use shearlab::lab::protocols::Protocol;
    let scene = small_biaxial();
    let p = |label: &str, step, rate, mass| Protocol {
        label: label.into(),
        step_factor: step,
        rate_factor: rate,
        mass_factor: mass,
        auto_safety: None,
        estimate: None,
    };
    // The scene's own protocol follows its `time_step: Auto(0.9)`; the pair compared for the
    // scaling keeps the step of the start of loading (× √s for the masses).
    let auto = scene.file.time_step.auto_safety();
    assert!(auto.is_some(), "the shipped scene's step is automatic");
    // Step × 2 of the scene's automatic step (1.6 × the fastest mode's limit) is a stability
    // study: it passes the set-up check and comes back as a row, failed or not, instead of
    // aborting the suite (it did, refused by the set-up check at the resume).
    let doubled = Protocol { auto_safety: auto.map(|s| 2.0 * s), ..p("step x2", 2.0, 1.0, 1.0) };
    let protocols = [Protocol::scene(auto), p("mass x4", 1.0, 1.0, 4.0), p("rate x2", 1.0, 2.0, 1.0), doubled];
    let suite = biaxial_suite(&scene, &protocols, |_| {}).unwrap_or_else(|e| panic!("{e}"));
    let [own, mass, rate, beyond] = &suite.results[..] else { panic!("four results") };
    for r in [own, mass, rate] {
        assert!(r.failed.is_none() && r.peak_strain > 0.0, "{}: {:?}", r.protocol.label, r.failed);
    }
    assert!(beyond.failed.is_some() || beyond.largest_dt_ratio > 1.0, "step x2: {:?}, {}", beyond.failed, beyond.largest_dt_ratio);
    // Restitution damping (c = 2ζ√(m*k)), no background damping in the loading, no gravity:
    // masses × 4 with the clock × 2 leave the equations of motion unchanged, so mass × 4 at the
    // scene's rate is rate × 2, position for position at every strain. The scaled products are
    // exact in binary (4, 2, ½), so bit for bit.
    assert_eq!(mass.steps, rate.steps);
    assert_eq!(mass.end.particles.position, rate.end.particles.position, "mass x4 is not rate x2");
    // Energies too: the kinetic energy ½(4m)(v/2)², friction, damping c v² Δt with c × 2.
    assert_eq!(format!("{:?}", mass.end.energy), format!("{:?}", rate.end.energy));
    assert_eq!(mass.residual, rate.residual);
    assert_eq!(mass.rows.len(), rate.rows.len());
    for (a, b) in mass.rows.iter().zip(&rate.rows) {
        assert_eq!((a.axial_strain, a.axial_stress), (b.axial_strain, b.axial_stress));
    }
    // The loading rate does matter here (I = 1.5e-3 → 3e-3): otherwise the equality above
    // would say nothing about the scaling.
    assert_ne!(own.end.particles.position, rate.end.particles.position);
    // The suite's "scene" protocol is what `shearlab run` steps: the same end state bit for bit.
    let out = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("target/test-out/protocol-scene");
    let _ = std::fs::remove_dir_all(&out);
    let mut app = headless_app(&scene, &out, 1, false).unwrap();
    finish_plugins(&mut app);
    while !app.world().resource::<DemStatus>().finished {
        app.update();
    }
    assert!(app.world().resource::<DemStatus>().error.is_none());
    let run = &app.world().resource::<DemSimulation>().0.state;
    assert_eq!((run.step, &run.particles.position), (suite.prepared.state.step + own.steps, &own.end.particles.position));
}

#[test]
fn rapier_resolves_an_impact_in_one_impulse_and_lets_a_pile_sink_where_soft_contacts_deform_as_glass() {
    use shearlab::lab::rapier_baseline::{impact, pile};
    let h = shearlab::lab::impact::co_t1::analytic();
    // CO-T1 (m = 11.7 g, ±10 m/s) with e = 0.5: rapier's contact lasts one step whatever the
    // step, and its impulse is the momentum change m (1 + e) v that the restitution prescribes
    // (to rounding), so its "force" impulse/Δt follows the step, not the material.
    let m = 2800.0 * 4.0 / 3.0 * std::f64::consts::PI * 0.01f64.powi(3);
    for dt in [1e-3, 1e-5, 1e-7] {
        let r = impact(dt, 0.5);
        assert_eq!(r.contact_steps, 1, "{r:?}");
        assert!((r.peak_force * dt / (m * 1.5 * 10.0) - 1.0).abs() < 1e-9, "{r:?}");
        assert!((r.rebound - 0.5).abs() < 1e-9, "{r:?}");
    }
    // Hertz's contact lasts 40 µs and peaks at 10.7 kN at this speed: no step gives both.
    assert!((3.9e-5..4.1e-5).contains(&h.duration) && (1.0e4..1.1e4).contains(&h.peak_force), "{h:?}");
    // A pile of 32 glass grains (r = 0.9–1.1 mm) dropped from a lattice, at rest after 0.3 s
    // (after 0.15 s it still bounced: its floor carried 2.2 × its weight, and a change of the
    // force sums' order by round-off moved the correlation below from 0.99 to 0.94). Energy
    // bounds any glass contact's overlap: it cannot store more than the potential energy the
    // fall released, W h with W the pile's weight (≤ 32 grains of r = 1.1 mm: 4.4 mN) and h the
    // lattice's height (≤ 6 mm), so (8/15) E* √R* δ^{5/2} ≤ W h with E* = E/(2(1 − ν²)) = 36 GPa,
    // R* ≥ 0.45 mm: δ ≤ 5.5e-6 m, 6e-3 of the radius. shearlab's grains keep below it; rapier's
    // sink far past it: its contacts are its solver's, no material's.
    let piles = pile(32, 0.3, &[1.0 / 60.0], 5).unwrap();
    let (rapier, soft) = (&piles[0], &piles[1]);
    let weight = 32.0 * 2500.0 * 4.0 / 3.0 * std::f64::consts::PI * 1.1e-3f64.powi(3) * 9.81;
    let (e_star, r_star) = (7.0e10 / (2.0 * (1.0 - 0.04)), 0.45e-3f64);
    let bound = (15.0 * weight * 6e-3 / (8.0 * e_star * r_star.sqrt())).powf(0.4) / 0.9e-3;
    assert!(soft.max_overlap_over_radius > 0.0 && soft.max_overlap_over_radius < bound, "{soft:?} bound {bound:e}");
    assert!(rapier.median_overlap_over_radius > bound, "{rapier:?} bound {bound:e}");
    // At rest the walls carry the weight (measured 0.996), and the soft contacts' forces follow
    // their overlaps: ranked against each pair's own Hertz force √R* δ^{3/2} (measured 0.9996).
    assert!((soft.support_over_weight - 1.0).abs() < 0.01, "{soft:?}");
    assert!(soft.force_overlap_correlation > 0.95, "{soft:?}");
}
