//! The lab's egui panels: controls and status (left), the colour bar and view options
//! (left), the REV inspector (right), the live plots (bottom).

use std::time::Instant;

use bevy::prelude::*;
use bevy_egui::{EguiContexts, egui};
use egui_plot::{Legend, Line, Plot, PlotPoints};

use super::fields::{COLOUR_BINS, GrainField, bin_colour};
use super::inspect::Inspection;
use super::view::{Orbit, select};
use super::{Colouring, Lab, LabAction};
use crate::analysis::homogenisation::field::{OVERLAY_NORMS, RevRow, quantity};
use crate::app::edits::{DemEdits, Edit, EditField};
use crate::app::runner::{DemControl, DemExperiment, DemSimulation, DemStatus};
use crate::io::chart::ColourRange;
use crate::lab::experiment::Stage;

/// Values typed into the edit boxes (SI), kept between frames.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EditBoxes {
    pub friction: f64,
    pub rolling_shape: f64,
    pub restitution: f64,
    pub strain_rate: f64,
    /// MPa in the box (Pa in the edit).
    pub pressure_mpa: f64,
}

/// UI-only state.
#[derive(Resource, Default)]
pub struct PanelState {
    pub edits: Option<EditBoxes>,
    pub open_path: String,
    pub replay_path: String,
    pub fixed: (f64, f64),
    pub pinned_norm: usize,
    /// Critical Δt and when it was computed (refreshed every 2 s: it loops over all pairs).
    pub critical: Option<(Instant, f64)>,
}

/// A thesis symbol in the characters egui's bundled fonts have: angle brackets as < >, the
/// phi variant as φ, a combining macron or tilde after its letter as ¯ or ~.
pub fn plain_symbol(s: &str) -> String {
    s.chars()
        .map(|c| match c {
            '⟨' => "<".to_string(),
            '⟩' => ">".to_string(),
            'ϕ' => "φ".to_string(),
            '\u{0304}' => "¯".to_string(),
            '\u{0303}' => "~".to_string(),
            c => c.to_string(),
        })
        .collect()
}

fn matrix(ui: &mut egui::Ui, id: &str, m: &nalgebra::Matrix3<f64>) {
    egui::Grid::new(id).striped(true).show(ui, |ui| {
        for r in 0..3 {
            for c in 0..3 {
                ui.monospace(format!("{:+.3e}", m[(r, c)]));
            }
            ui.end_row();
        }
    });
}

/// The colour bar: the 64 bins left to right, the span and unit under it.
fn colour_bar(ui: &mut egui::Ui, lab: &Lab, label: &str, unit: &str) {
    ui.label(plain_symbol(&format!("{label} [{unit}]")));
    let (rect, _) = ui.allocate_exact_size(egui::vec2(256.0, 16.0), egui::Sense::hover());
    let w = rect.width() / COLOUR_BINS as f32;
    for k in 0..COLOUR_BINS {
        let c = bin_colour(k);
        let r = egui::Rect::from_min_size(rect.min + egui::vec2(k as f32 * w, 0.0), egui::vec2(w + 0.5, rect.height()));
        ui.painter().rect_filled(r, 0.0, egui::Color32::from_rgb(c[0], c[1], c[2]));
    }
    match lab.binned.span {
        Some((lo, hi)) => {
            ui.horizontal(|ui| {
                ui.monospace(format!("{lo:.3e}"));
                ui.add_space(120.0);
                ui.monospace(format!("{hi:.3e}"));
            });
            if lab.binned.clipped {
                ui.small("some grains lie beyond the bar (they take its end colours)");
            }
        }
        None => {
            ui.small("no finite values yet");
        }
    }
}

/// Draws every panel.
#[allow(clippy::too_many_arguments)]
pub fn draw_panels(
    mut contexts: EguiContexts,
    mut lab: ResMut<Lab>,
    mut ui_state: Local<PanelState>,
    mut control: ResMut<DemControl>,
    mut edits: ResMut<DemEdits>,
    mut orbit: ResMut<Orbit>,
    sim: Res<DemSimulation>,
    status: Res<DemStatus>,
    experiment: Option<Res<DemExperiment>>,
    mut camera: Query<&mut Camera, With<Camera3d>>,
    window: Query<&Window, With<bevy::window::PrimaryWindow>>,
) -> Result {
    let ctx = contexts.ctx_mut()?.clone();
    let mut root = egui::Ui::new(
        ctx.clone(),
        "lab".into(),
        egui::UiBuilder::new().layer_id(egui::LayerId::background()).max_rect(ctx.viewport_rect()),
    );
    let st = &sim.0.state;
    let lab = &mut *lab;
    if ui_state.edits.is_none() || std::mem::take(&mut lab.panel_reset) {
        ui_state.edits = Some(edit_boxes(st, experiment.as_deref()));
    }
    egui::Panel::left("controls").resizable(false).exact_size(300.0).show(&mut root, |ui| {
        egui::ScrollArea::vertical().show(ui, |ui| {
            ui.heading("shearlab");
            scene_section(ui, lab, &mut ui_state);
            ui.separator();
            run_section(ui, lab, &mut control, &status);
            ui.separator();
            status_section(ui, lab, &mut ui_state, &sim, &status, experiment.as_deref());
            ui.separator();
            edit_section(ui, lab, &mut ui_state, &mut edits, experiment.as_deref());
            ui.separator();
            colour_section(ui, lab, &mut ui_state);
            ui.separator();
            view_section(ui, lab, &mut orbit, st);
        });
    });
    egui::Panel::right("inspector").resizable(false).exact_size(340.0).show(&mut root, |ui| {
        egui::ScrollArea::vertical().show(ui, |ui| inspector_section(ui, lab, &mut ui_state, st));
    });
    egui::Panel::bottom("plots").resizable(false).exact_size(210.0).show(&mut root, |ui| plots(ui, lab));
    // The 3-D view renders only between the panels (nothing is drawn twice, and the scene's
    // centre is the free area's centre).
    let free = root.available_rect_before_wrap();
    if let (Ok(mut cam), Ok(window)) = (camera.single_mut(), window.single()) {
        let s = window.scale_factor();
        let min = UVec2::new((free.min.x * s).max(0.0) as u32, (free.min.y * s).max(0.0) as u32);
        let size = UVec2::new((free.width() * s).max(1.0) as u32, (free.height() * s).max(1.0) as u32);
        let size = size.min(UVec2::new(window.physical_width(), window.physical_height()).saturating_sub(min).max(UVec2::ONE));
        let same = cam.viewport.as_ref().is_some_and(|v| v.physical_position == min && v.physical_size == size);
        if !same {
            cam.viewport = Some(bevy::camera::Viewport { physical_position: min, physical_size: size, ..default() });
        }
    }
    Ok(())
}

fn edit_boxes(st: &crate::dem::SimState, experiment: Option<&DemExperiment>) -> EditBoxes {
    let mat = experiment.map_or(0, |e| e.0.plan.specimen_material as usize);
    let m = &st.materials[mat.min(st.materials.len().saturating_sub(1))];
    let (mut rate, mut p) = (1.0, 0.1);
    if let Some(e) = experiment {
        for s in &e.0.plan.stages {
            match s {
                Stage::Load { strain_rate, .. } => rate = *strain_rate,
                Stage::Confine { pressure, .. } => p = pressure * 1e-6,
                _ => {}
            }
        }
    }
    let e = match m.normal_damping {
        crate::dem::material::NormalDamping::Restitution(e) => e,
        _ => 1.0,
    };
    EditBoxes { friction: m.static_friction, rolling_shape: m.rolling_shape, restitution: e, strain_rate: rate, pressure_mpa: p }
}

fn scene_section(ui: &mut egui::Ui, lab: &mut Lab, ui_state: &mut PanelState) {
    let name = |p: &std::path::Path| p.file_name().map_or_else(String::new, |n| n.to_string_lossy().into_owned());
    let mut chosen = None;
    egui::ComboBox::from_label("scene").selected_text(name(&lab.scene_path)).width(190.0).show_ui(ui, |ui| {
        for s in &lab.scenes {
            if ui.selectable_label(*s == lab.scene_path, name(s)).clicked() {
                chosen = Some(s.clone());
            }
        }
    });
    if let Some(s) = chosen {
        lab.pending.push(LabAction::Load(s));
    }
    ui.horizontal(|ui| {
        ui.add(egui::TextEdit::singleline(&mut ui_state.open_path).hint_text("scene file…").desired_width(200.0));
        if ui.button("Open").clicked() && !ui_state.open_path.is_empty() {
            lab.pending.push(LabAction::Load(ui_state.open_path.clone().into()));
        }
    });
    ui.horizontal(|ui| {
        ui.add(egui::TextEdit::singleline(&mut ui_state.replay_path).hint_text("run folder to replay…").desired_width(200.0));
        if ui.button("Replay").clicked() && !ui_state.replay_path.is_empty() {
            lab.pending.push(LabAction::Replay(ui_state.replay_path.clone().into()));
        }
    });
    if let Some((path, _)) = &lab.loading {
        ui.horizontal(|ui| {
            ui.spinner();
            ui.label(format!("building {} (packing)…", path.display()));
        });
    }
    if let Some(m) = &lab.message {
        ui.colored_label(egui::Color32::from_rgb(255, 110, 90), m);
    }
}

fn run_section(ui: &mut egui::Ui, lab: &mut Lab, control: &mut DemControl, status: &DemStatus) {
    if let Some(r) = &lab.replay {
        ui.label(format!("replay of {} ({} states)", r.dir.display(), r.states.len()));
        let mut k = r.current;
        let last = r.states.len() - 1;
        if ui.add(egui::Slider::new(&mut k, 0..=last).text("state")).changed() {
            lab.pending.push(LabAction::Seek(k));
        }
        ui.label(format!("step {}", r.states[r.current]));
        if ui.button("Back to the scene").clicked() {
            lab.pending.push(LabAction::Reset);
        }
        return;
    }
    ui.horizontal(|ui| {
        let label = if control.paused { "▶ Play" } else { "⏸ Pause" };
        if ui.button(label).clicked() {
            control.paused = !control.paused;
        }
        if ui.button("Step").clicked() {
            control.paused = true;
            control.single_steps += 1;
        }
        if ui.button("Step 100").clicked() {
            control.paused = true;
            control.single_steps += 100;
        }
        if ui.button("Reset").clicked() {
            lab.pending.push(LabAction::Reset);
        }
    });
    ui.add(egui::Slider::new(&mut lab.budget.share, 0.1..=0.9).text("physics share of a frame"));
    match lab.recording.clone() {
        None => {
            if ui.button("Record to rerun").clicked() {
                lab.pending.push(LabAction::Record(true));
            }
        }
        Some(path) => {
            ui.horizontal(|ui| {
                if ui.button("Stop recording").clicked() {
                    lab.pending.push(LabAction::Record(false));
                }
                ui.small(format!("recording to {}", path.display()));
            });
        }
    }
    if status.writing_outputs {
        ui.horizontal(|ui| {
            ui.spinner();
            ui.label("writing the run's outputs (band analysis, charts, summary)");
        });
    } else if status.finished {
        ui.label("the run has ended (Reset runs it again)");
    }
    if let Some(e) = &status.error {
        ui.colored_label(egui::Color32::from_rgb(255, 110, 90), format!("stopped: {e}"));
    }
}

fn status_section(
    ui: &mut egui::Ui,
    lab: &Lab,
    ui_state: &mut PanelState,
    sim: &DemSimulation,
    status: &DemStatus,
    experiment: Option<&DemExperiment>,
) {
    let st = &sim.0.state;
    let experiment = if lab.replay.is_some() { None } else { experiment };
    if let Some(e) = experiment {
        let stage = e.0.stage();
        let name = stage.map_or("done", |s| s.kind().name());
        let progress = match stage {
            Some(Stage::Load { until_strain, .. }) => {
                format!(" — ε_a {:.3} % of {:.1} %", e.0.last().axial_strain * 100.0, until_strain * 100.0)
            }
            _ => String::new(),
        };
        ui.label(format!("stage {}/{}: {name}{progress}", (e.0.stage_index() + 1).min(e.0.plan.stages.len()), e.0.plan.stages.len()));
    }
    let fresh = ui_state.critical.is_some_and(|(t, _)| t.elapsed().as_secs_f64() < 2.0);
    if !fresh {
        let c = sim.0.critical_time_step().smallest().map_or(f64::NAN, |l| l.dt);
        ui_state.critical = Some((Instant::now(), c));
    }
    let critical = ui_state.critical.map_or(f64::NAN, |c| c.1);
    let n = st.particles.len();
    egui::Grid::new("status").show(ui, |ui| {
        let mut row = |k: &str, v: String| {
            ui.label(k);
            ui.monospace(v);
            ui.end_row();
        };
        row("step", status.step.to_string());
        row("time", format!("{:.4e} s", st.time));
        row("particles", n.to_string());
        if lab.replay.is_none() {
            row("particle-steps/s", format!("{:.3e}", lab.steps_per_second * n as f64));
        }
        row("frames/s", format!("{:.1}", lab.fps));
        row("Δt / critical", format!("{:.3e} / {:.3e} s", st.dt, critical));
        row("kinetic energy", format!("{:.3e} J", st.energy.kinetic));
        row("balance residual", format!("{:.3e} J", st.energy.balance_residual()));
        row("contacts", status.contacts.to_string());
        if let Some(e) = experiment {
            let m = e.0.last();
            row("inertial number", format!("{:.2e}", m.inertial_number));
            row("coordination", format!("{:.2}", m.coordination));
        }
    });
}

fn edit_section(ui: &mut egui::Ui, lab: &Lab, ui_state: &mut PanelState, edits: &mut DemEdits, experiment: Option<&DemExperiment>) {
    let _ = lab;
    ui.label("edits (checked as the scene loader checks)");
    let mat = experiment.map_or(0, |e| e.0.plan.specimen_material as usize);
    let Some(b) = ui_state.edits.as_mut() else { return };
    let mut queue = |field, value| edits.queue.push(Edit { field, value });
    egui::Grid::new("edits").show(ui, |ui| {
        ui.label("friction μ");
        ui.add(egui::DragValue::new(&mut b.friction).speed(0.01));
        if ui.button("apply").clicked() {
            queue(EditField::Friction { material: mat }, b.friction);
        }
        ui.end_row();
        ui.label("rolling c_s");
        ui.add(egui::DragValue::new(&mut b.rolling_shape).speed(0.05));
        if ui.button("apply").clicked() {
            queue(EditField::RollingShape { material: mat }, b.rolling_shape);
        }
        ui.end_row();
        ui.label("restitution e");
        ui.add(egui::DragValue::new(&mut b.restitution).speed(0.01));
        if ui.button("apply").clicked() {
            queue(EditField::Restitution { material: mat }, b.restitution);
        }
        ui.end_row();
        if experiment.is_some() {
            ui.label("strain rate [1/s]");
            ui.add(egui::DragValue::new(&mut b.strain_rate).speed(0.05));
            if ui.button("apply").clicked() {
                queue(EditField::StrainRate, b.strain_rate);
            }
            ui.end_row();
            ui.label("pressure [MPa]");
            ui.add(egui::DragValue::new(&mut b.pressure_mpa).speed(0.005));
            if ui.button("apply").clicked() {
                queue(EditField::ConfiningPressure, b.pressure_mpa * 1e6);
            }
            ui.end_row();
        }
    });
    if let Some(r) = &edits.refused {
        ui.colored_label(egui::Color32::from_rgb(255, 110, 90), r);
    }
    if let Some(a) = edits.accepted.last() {
        ui.small(format!("{} accepted; last: {} {:.3e} → {:.3e} at step {}", edits.accepted.len(), a.field, a.old, a.new, a.step));
    }
}

fn colour_section(ui: &mut egui::Ui, lab: &mut Lab, ui_state: &mut PanelState) {
    let current = match lab.colouring {
        Colouring::Field(f) => f.label().0.to_string(),
        Colouring::RevNorm(n) => format!("REV {}", plain_symbol(quantity(n).map_or(n, |q| q.symbol))),
    };
    let mut chosen = None;
    egui::ComboBox::from_label("colour by").selected_text(current).width(190.0).show_ui(ui, |ui| {
        for f in GrainField::ALL {
            if ui.selectable_label(lab.colouring == Colouring::Field(f), f.label().0).clicked() {
                chosen = Some(Colouring::Field(f));
            }
        }
        ui.separator();
        for n in OVERLAY_NORMS {
            let label = quantity(n).map_or(n.to_string(), |q| format!("REV {}", plain_symbol(q.symbol)));
            if ui.selectable_label(lab.colouring == Colouring::RevNorm(n), label).clicked() {
                chosen = Some(Colouring::RevNorm(n));
            }
        }
    });
    if let Some(c) = chosen {
        lab.colouring = c;
        lab.dirty = true;
    }
    let mut auto = !matches!(lab.range, ColourRange::Fixed { .. });
    ui.horizontal(|ui| {
        if ui.checkbox(&mut auto, "auto range (2–98 %)").changed() {
            lab.range = if auto {
                ColourRange::ROBUST
            } else {
                let (lo, hi) = lab.binned.span.unwrap_or((0.0, 1.0));
                ui_state.fixed = (lo, hi);
                ColourRange::Fixed { lo, hi }
            };
            lab.dirty = true;
        }
    });
    if !auto {
        ui.horizontal(|ui| {
            let a = ui.add(egui::DragValue::new(&mut ui_state.fixed.0).speed(1e-3).prefix("lo "));
            let b = ui.add(egui::DragValue::new(&mut ui_state.fixed.1).speed(1e-3).prefix("hi "));
            if (a.changed() || b.changed()) && ui_state.fixed.1 > ui_state.fixed.0 {
                lab.range = ColourRange::Fixed { lo: ui_state.fixed.0, hi: ui_state.fixed.1 };
                lab.dirty = true;
            }
        });
    }
    let (label, unit) = match lab.colouring {
        Colouring::Field(f) => f.label(),
        Colouring::RevNorm(n) => quantity(n).map_or((n, ""), |q| (q.symbol, q.unit)),
    };
    colour_bar(ui, lab, label, unit);
    if let Colouring::RevNorm(_) = lab.colouring {
        let age = lab.rev_job.last.as_ref().map(|(s, _)| *s);
        ui.small(match (age, lab.rev_job.is_running()) {
            (Some(s), _) => format!("REV field of step {s} at d_R = {:.1} d50 (refreshed off the frame)", lab.rev_size_d50),
            (None, true) => "computing the REV field…".into(),
            (None, false) => "no REV field yet".into(),
        });
    }
}

fn view_section(ui: &mut egui::Ui, lab: &mut Lab, orbit: &mut Orbit, st: &crate::dem::SimState) {
    ui.horizontal_wrapped(|ui| {
        for (flag, name) in [
            (&mut lab.show_bonds, "bonds"),
            (&mut lab.show_contacts, "contact forces"),
            (&mut lab.show_membrane, "membrane"),
            (&mut lab.show_walls, "walls"),
        ] {
            ui.checkbox(flag, name);
        }
    });
    let mut clip = lab.clip.is_some();
    if ui.checkbox(&mut clip, "clipping slab (across y)").changed() {
        let ys: Vec<f64> = st.particles.position.iter().map(|x| x.y).filter(|y| y.is_finite()).collect();
        let (lo, hi) = ys.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &y| (a.min(y), b.max(y)));
        lab.clip = clip.then(|| (0.5 * (lo + hi), 0.1 * (hi - lo).max(1e-6)));
        lab.dirty = true;
    }
    if let Some((c, half)) = lab.clip.as_mut() {
        let (mut cm, mut hm) = (*c * 1e3, *half * 1e3);
        let a = ui.add(egui::DragValue::new(&mut cm).speed(0.05).prefix("centre ").suffix(" mm"));
        let b = ui.add(egui::DragValue::new(&mut hm).speed(0.05).prefix("half ").suffix(" mm"));
        if a.changed() || b.changed() {
            *c = cm * 1e-3;
            *half = hm.max(1e-3) * 1e-3;
            lab.dirty = true;
        }
    }
    if ui.button("Look along the depth (y)").clicked() {
        *orbit = Orbit::ALONG_DEPTH;
    }
    ui.small("left drag: rotate · right drag: pan · wheel: zoom · click a grain: its REV");
}

fn norm_rows(ui: &mut egui::Ui, row: &RevRow) {
    egui::Grid::new("norms").striped(true).show(ui, |ui| {
        for n in OVERLAY_NORMS {
            if let Ok(q) = quantity(n) {
                ui.label(plain_symbol(q.symbol));
                ui.monospace(format!("{:.3e} {}", (q.get)(row), q.unit));
                ui.end_row();
            }
        }
    });
}

/// The live band: plane, width, the polarisation of the grains' rotation axes in it (Fig 5.8)
/// and the rotation profile across it (Fig 5.9).
fn band_section(ui: &mut egui::Ui, lab: &Lab) {
    ui.heading("shear band");
    let Some((step, band)) = &lab.band_job.last else {
        ui.label(if lab.band_job.is_running() { "detecting…" } else { "detected once loading has begun" });
        return;
    };
    let band = match band {
        Ok(b) => b,
        Err(e) => {
            ui.colored_label(egui::Color32::from_rgb(255, 170, 60), format!("no band at step {step}: {e}"));
            return;
        }
    };
    let width = band.width.as_ref().map_or("no width (flat profile)".to_string(), |w| format!("FWHM {:.1} d50", w.fwhm_d50));
    ui.label(format!("step {step}: θ = {:.1}° from the horizontal, {width}", band.inclination_deg));
    ui.label(format!(
        "localisation L = {:.2} ({:.1} σ above a homogeneous specimen)",
        band.localisation.ratio,
        if band.localisation.sigma > 0.0 { (band.localisation.ratio - 1.0) / band.localisation.sigma } else { 0.0 }
    ));
    if let Some(p) = &band.polarisation {
        ui.label(format!("rotation axes in the band: polarisation ratio {:.2} (isotropic 1); up = dip, right = strike", p.ratio));
        polar_histogram(ui, p);
    }
    let profile: Vec<[f64; 2]> = band.profile.iter().filter(|b| b.used).map(|b| [b.distance_d50, b.mean_rotation_rad]).collect();
    Plot::new("band_profile").height(120.0).x_axis_label("distance from the band [d50]").y_axis_label("mean |φ| [rad]").show(ui, |p| {
        p.line(Line::new("rotation across the band", PlotPoints::from(profile)));
    });
}

/// Cells of (axis angle ψ, |φ|) as annular sectors coloured by count (the PNG's map).
fn polar_histogram(ui: &mut egui::Ui, p: &crate::analysis::band::Polarisation) {
    let size = 200.0;
    let (rect, _) = ui.allocate_exact_size(egui::vec2(size, size), egui::Sense::hover());
    let c = rect.center();
    let (na, nm) = (p.psi_edges_deg.len() - 1, p.magnitude_edges_rad.len() - 1);
    let rmax = p.magnitude_edges_rad[nm].max(1e-12);
    let most = p.counts.iter().copied().max().unwrap_or(0).max(1) as f64;
    let point = |deg: f64, r: f64| {
        let a = deg.to_radians();
        let r = (r / rmax) as f32 * (size * 0.5 - 2.0);
        c + egui::vec2(r * a.sin() as f32, -r * a.cos() as f32)
    };
    for (k, &count) in p.counts.iter().enumerate() {
        let (a, m) = (k / nm, k % nm);
        if a >= na || count == 0 {
            continue;
        }
        let (a0, a1) = (p.psi_edges_deg[a], p.psi_edges_deg[a + 1]);
        let (r0, r1) = (p.magnitude_edges_rad[m], p.magnitude_edges_rad[m + 1]);
        let steps = 6;
        let mut pts: Vec<egui::Pos2> = (0..=steps).map(|s| point(a0 + (a1 - a0) * s as f64 / steps as f64, r1)).collect();
        pts.extend((0..=steps).rev().map(|s| point(a0 + (a1 - a0) * s as f64 / steps as f64, r0)));
        let col = crate::io::chart::colour_map(count as f64 / most);
        // egui fills convex shapes: each sector is split into quads, which are convex.
        for s in 0..steps {
            let quad = vec![pts[s], pts[s + 1], pts[2 * steps + 1 - (s + 1)], pts[2 * steps + 1 - s]];
            ui.painter().add(egui::Shape::convex_polygon(quad, egui::Color32::from_rgb(col[0], col[1], col[2]), egui::Stroke::NONE));
        }
    }
    ui.painter().circle_stroke(c, size * 0.5 - 2.0, egui::Stroke::new(1.0, egui::Color32::GRAY));
    ui.painter()
        .line_segment([c - egui::vec2(0.0, size * 0.5), c + egui::vec2(0.0, size * 0.5)], egui::Stroke::new(1.0, egui::Color32::DARK_GRAY));
}

fn inspector_section(ui: &mut egui::Ui, lab: &mut Lab, ui_state: &mut PanelState, st: &crate::dem::SimState) {
    band_section(ui, lab);
    ui.separator();
    ui.heading("REV inspector");
    let mut size = lab.rev_size_d50;
    if ui.add(egui::Slider::new(&mut size, 2.0..=8.0).text("d_R / d50")).changed() {
        lab.rev_size_d50 = size;
        if let Some(g) = lab.inspection.as_ref().map(|i| i.grain) {
            select(lab, st, g);
        }
        if let Colouring::RevNorm(_) = lab.colouring {
            lab.rev_job.invalidate();
        }
    }
    let Some(ins) = lab.inspection.clone() else {
        ui.label("click a grain to inspect its REV");
        return;
    };
    show_inspection(ui, &ins);
    ui.horizontal(|ui| {
        if ui.button("Pin").clicked() && !lab.pinned.iter().any(|(g, _)| *g == ins.grain) {
            lab.pinned.push((ins.grain, vec![(st.time, ins.row.clone())]));
        }
        if ui.button("Clear").clicked() {
            lab.inspection = None;
            lab.dirty = true;
        }
    });
    if !lab.pinned.is_empty() {
        ui.separator();
        ui.label("pinned REVs: a norm against time");
        egui::ComboBox::from_id_salt("pinned_norm").selected_text(OVERLAY_NORMS[ui_state.pinned_norm]).show_ui(ui, |ui| {
            for (k, n) in OVERLAY_NORMS.iter().enumerate() {
                ui.selectable_value(&mut ui_state.pinned_norm, k, *n);
            }
        });
        let q = quantity(OVERLAY_NORMS[ui_state.pinned_norm]).expect("a known norm");
        Plot::new("pinned").height(150.0).legend(Legend::default()).x_axis_label("t [s]").show(ui, |p| {
            for (g, hist) in &lab.pinned {
                let pts: Vec<[f64; 2]> = hist.iter().filter(|(_, r)| r.is_ok()).map(|(t, r)| [*t, (q.get)(r)]).collect();
                p.line(Line::new(format!("grain {g}"), PlotPoints::from(pts)));
            }
        });
    }
}

fn show_inspection(ui: &mut egui::Ui, ins: &Inspection) {
    ui.label(format!("grain {} · d_R = {:.1} d50 = {:.3} mm", ins.grain, ins.size_d50, ins.diameter * 1e3));
    let r = &ins.row;
    if !r.error.is_empty() {
        ui.colored_label(egui::Color32::from_rgb(255, 170, 60), format!("no REV: {}", r.error));
        return;
    }
    ui.label(format!(
        "V_R = {:.3e} m³ · {} grains ({} on ∂R) · hull quality {:.2} · ν_R {:.3}",
        r.volume, r.members, r.boundary, r.hull_quality, r.solid_fraction
    ));
    if let Some(t) = &ins.tensors {
        for (name, m) in [
            ("⟨T⟩ [Pa]", &t.cauchy),
            ("⟨M̄⟩ [N/m]", &t.couple),
            ("⟨T_M − T⟩ [Pa]", &t.stress_difference),
            ("⟨ε⟩ [1]", &t.strain),
            ("⟨κ̄⟩ [rad/m]", &t.curvature),
            ("⟨(ε_m)_B⟩ [1]", &t.microstrain),
        ] {
            ui.label(plain_symbol(name));
            matrix(ui, name, m);
        }
        ui.label(format!("work split W_sf {:.3e}, W_mp {:.3e}, W_ms {:.3e} J/m³", t.work.w_sf, t.work.w_mp, t.work.w_ms));
    }
    ui.collapsing("norms (HOMOGENISATION.md §6)", |ui| norm_rows(ui, r));
}

fn plots(ui: &mut egui::Ui, lab: &Lab) {
    let h = &lab.history;
    let width = (ui.available_width() / 4.0 - 8.0).max(120.0);
    let height = (ui.available_height() - 8.0).max(80.0);
    let legend = || Legend::default().position(egui_plot::Corner::LeftTop).background_alpha(0.5);
    let series = |f: &dyn Fn(&super::PlotRow) -> Option<[f64; 2]>| -> PlotPoints<'static> {
        PlotPoints::from(h.iter().filter_map(f).collect::<Vec<_>>())
    };
    ui.horizontal(|ui| {
        Plot::new("stress_strain").width(width).height(height).x_axis_label("ε_a [%]").y_axis_label("σ_a [MPa]").show(ui, |p| {
            p.line(Line::new(
                "axial stress",
                series(&|r| r.measurement.filter(|_| r.loading).map(|m| [m.axial_strain * 100.0, m.axial_stress * 1e-6])),
            ));
        });
        Plot::new("volumetric").width(width).height(height).x_axis_label("ε_a [%]").y_axis_label("ε_v [%]").show(ui, |p| {
            p.line(Line::new(
                "volumetric strain",
                series(&|r| r.measurement.filter(|_| r.loading).map(|m| [m.axial_strain * 100.0, m.volumetric_strain * 100.0])),
            ));
        });
        Plot::new("energies").width(width).height(height).legend(legend()).x_axis_label("t [s]").y_axis_label("J").show(ui, |p| {
            p.line(Line::new("kinetic", series(&|r| Some([r.time, r.kinetic]))));
            p.line(Line::new("elastic", series(&|r| Some([r.time, r.elastic]))));
            p.line(Line::new("friction", series(&|r| Some([r.time, r.friction]))));
            p.line(Line::new("damping", series(&|r| Some([r.time, r.damping]))));
            p.line(Line::new("residual", series(&|r| Some([r.time, r.residual]))));
        });
        Plot::new("bonds_coordination").width(width).height(height).legend(legend()).x_axis_label("t [s]").show(ui, |p| {
            p.line(Line::new("broken bonds [%]", series(&|r| Some([r.time, r.measurement.map_or(r.broken as f64, |m| m.broken_percent)]))));
            p.line(Line::new("coordination", series(&|r| r.measurement.map(|m| [r.time, m.coordination]))));
        });
    });
}
