//! The scripted run of the window test (`shearlab lab SCENE --self-test DIR`): the real app
//! plays a number of frames, pauses, clicks the grain at the specimen's centre on screen by a
//! synthetic mouse event, waits for the inspector, saves a screenshot and writes what it saw
//! to `DIR/selftest.json`, then presses Reset and waits for the scene to be rebuilt on its
//! worker thread, counting the frames drawn meanwhile, and exits. The test (tests/suite/window.rs) reads both: the pixels
//! for grains, the colour bar and the panels, the report for the inspector's REV.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use bevy::input::ButtonState;
use bevy::input::mouse::MouseButtonInput;
use bevy::prelude::*;
use bevy::render::view::screenshot::{Screenshot, ScreenshotCaptured};
use bevy::window::PrimaryWindow;
use serde::Serialize;

use super::view::{Grain, ViewFrame};
use super::{Lab, LabAction};
use crate::app::runner::{DemControl, DemExperiment, DemSimulation, DemStatus};
use crate::io::atomic::write_atomic;

/// Frames the self-test plays before it clicks, unless `SHEARLAB_SELFTEST_FRAMES` says more
/// (the frame-rate measurement of the README plays 300).
pub const PLAY_FRAMES: u32 = 30;

/// `SHEARLAB_SELFTEST_UNTIL_STRAIN=ε`: play until the experiment's axial strain reaches ε
/// (or the run ends) instead of a number of frames, without recording: the README's "band
/// forming" screenshot is taken this way, live, in the loading stage.
pub const UNTIL_STRAIN_VAR: &str = "SHEARLAB_SELFTEST_UNTIL_STRAIN";

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    Play,
    Click,
    Release,
    Wait(u32),
    Shot,
    Saving(u32),
    /// Reset pressed: frames drawn while the scene is rebuilt on its worker thread.
    Resetting {
        frames: u32,
        seen_loading: bool,
    },
}

#[derive(Resource)]
struct SelfTest {
    dir: PathBuf,
    play_frames: u32,
    /// Play until this axial strain instead (see [`UNTIL_STRAIN_VAR`]).
    until_strain: Option<f64>,
    frames: u32,
    phase: Phase,
    /// Wall clock, step and physics seconds at the start of play.
    started: Option<(Instant, u64, f64)>,
    /// Wall seconds, steps and physics seconds of the play.
    played: Option<(f64, u64, f64)>,
    saved: Arc<Mutex<Option<Result<PathBuf, String>>>>,
    clicked_at: Option<Vec2>,
    /// The file the record button wrote.
    recording: Option<PathBuf>,
    report: Option<Report>,
}

/// What the self-test saw.
#[derive(Debug, Clone, Serialize)]
struct Report {
    scene: String,
    particles: usize,
    grain_entities: usize,
    frames_played: u32,
    /// The axial strain when play stopped (an experiment's scene).
    axial_strain: Option<f64>,
    /// Frames per second and physics steps per second over the played frames.
    fps: f64,
    steps_per_second: f64,
    particle_steps_per_second: f64,
    /// Particle-steps per second of the time the physics ran (compare with headless).
    physics_particle_steps_per_second: f64,
    /// The physics' share of the played wall time.
    physics_share: f64,
    steps: u64,
    clicked_at: Option<[f32; 2]>,
    inspected_grain: Option<usize>,
    inspector_error: Option<String>,
    inspector_members: usize,
    tensors_finite: bool,
    colour_span: Option<(f64, f64)>,
    screenshot: Option<String>,
    screenshot_error: Option<String>,
    /// The recording made with the record button over the played frames.
    recording: Option<String>,
    /// After the screenshot, Reset: frames drawn while the scene was rebuilt (the window
    /// answers during a build), and the step and particles of the rebuilt run.
    reset_frames_while_building: u32,
    reset_step: Option<u64>,
    reset_particles: Option<usize>,
}

pub fn add(app: &mut App, dir: PathBuf) {
    let play_frames = std::env::var("SHEARLAB_SELFTEST_FRAMES").ok().and_then(|s| s.parse().ok()).unwrap_or(PLAY_FRAMES);
    app.insert_resource(SelfTest {
        dir,
        play_frames,
        until_strain: std::env::var(UNTIL_STRAIN_VAR).ok().and_then(|s| s.parse().ok()),
        frames: 0,
        phase: Phase::Play,
        started: None,
        played: None,
        saved: Arc::new(Mutex::new(None)),
        clicked_at: None,
        recording: None,
        report: None,
    })
    .add_systems(Update, drive.after(super::view::pick_on_click));
}

/// Encodes an 8-bit RGBA or BGRA screenshot as an RGB PNG at `path` (atomically).
fn save_png(path: &Path, image: &Image) -> Result<(), String> {
    let (w, h) = (image.width(), image.height());
    let data = image.data.as_ref().ok_or("the screenshot has no pixels")?;
    let bgra = format!("{:?}", image.texture_descriptor.format).starts_with("Bgra");
    let mut rgb = Vec::with_capacity((w * h * 3) as usize);
    for px in data.chunks_exact(4) {
        if bgra {
            rgb.extend_from_slice(&[px[2], px[1], px[0]]);
        } else {
            rgb.extend_from_slice(&px[..3]);
        }
    }
    let mut bytes = vec![];
    {
        let mut enc = png::Encoder::new(&mut bytes, w, h);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut writer = enc.write_header().map_err(|e| e.to_string())?;
        writer.write_image_data(&rgb).map_err(|e| e.to_string())?;
    }
    write_atomic(path, &bytes).map_err(|e| format!("{}: {e}", path.display()))
}

#[allow(clippy::too_many_arguments)]
fn drive(
    mut commands: Commands,
    mut test: ResMut<SelfTest>,
    mut control: ResMut<DemControl>,
    status: Res<DemStatus>,
    mut lab: ResMut<Lab>,
    sim: Res<DemSimulation>,
    experiment: Option<Res<DemExperiment>>,
    frame: Res<ViewFrame>,
    grains: Query<&Grain>,
    mut windows: Query<(Entity, &mut Window), With<PrimaryWindow>>,
    camera: Query<(&Camera, &GlobalTransform), With<Camera3d>>,
    mut buttons: MessageWriter<MouseButtonInput>,
    mut exit: MessageWriter<AppExit>,
) {
    test.frames += 1;
    let st = &sim.0.state;
    let Ok((window_entity, mut window)) = windows.single_mut() else { return };
    match test.phase {
        Phase::Play => {
            if test.started.is_none() {
                test.started = Some((Instant::now(), st.step, status.step_seconds));
                control.paused = false;
                // The record button, pressed for the played frames.
                if lab.replay.is_none() && test.until_strain.is_none() {
                    lab.pending.push(LabAction::Record(true));
                }
            }
            let strain = experiment.as_ref().map(|e| e.0.last().axial_strain);
            let done = match test.until_strain {
                Some(until) => strain.is_some_and(|e| e >= until) || status.finished,
                None => test.frames >= test.play_frames,
            };
            if done {
                test.play_frames = test.frames;
                let (t0, s0, p0) = test.started.expect("set above");
                test.played = Some((t0.elapsed().as_secs_f64(), st.step - s0, status.step_seconds - p0));
                control.paused = true;
                test.phase = Phase::Click;
            }
        }
        Phase::Click => {
            test.recording = lab.recording.clone();
            if test.recording.is_some() {
                lab.pending.push(LabAction::Record(false));
            }
            // The specimen's centre on screen: a ray through it enters the front grain.
            let Ok((cam, tf)) = camera.single() else { return };
            let target = frame.to_view(&frame.centre);
            if let Ok(p) = cam.world_to_viewport(tf, target) {
                window.set_cursor_position(Some(p));
                test.clicked_at = Some(p);
                buttons.write(MouseButtonInput { button: MouseButton::Left, state: ButtonState::Pressed, window: window_entity });
            }
            test.phase = Phase::Release;
        }
        Phase::Release => {
            buttons.write(MouseButtonInput { button: MouseButton::Left, state: ButtonState::Released, window: window_entity });
            test.phase = Phase::Wait(0);
        }
        Phase::Wait(k) => {
            // A few frames for the highlight and the inspector panel to be drawn.
            test.phase = if k >= 5 { Phase::Shot } else { Phase::Wait(k + 1) };
        }
        Phase::Shot => {
            let path = test.dir.join("lab.png");
            let saved = test.saved.clone();
            commands.spawn(Screenshot::primary_window()).observe(move |shot: On<ScreenshotCaptured>| {
                let r = save_png(&path, &shot.image).map(|()| path.clone());
                *saved.lock().expect("not poisoned") = Some(r);
            });
            test.phase = Phase::Saving(0);
        }
        Phase::Saving(k) => {
            let saved = test.saved.lock().expect("not poisoned").clone();
            if saved.is_none() && k < 600 {
                test.phase = Phase::Saving(k + 1);
                return;
            }
            let (secs, steps, physics) = test.played.unwrap_or((f64::NAN, 0, f64::NAN));
            let ins = lab.inspection.as_ref();
            let report = Report {
                scene: lab.scene_path.display().to_string(),
                particles: st.particles.len(),
                grain_entities: grains.iter().count(),
                frames_played: test.play_frames,
                axial_strain: experiment.as_ref().map(|e| e.0.last().axial_strain),
                fps: test.play_frames as f64 / secs,
                steps_per_second: steps as f64 / secs,
                particle_steps_per_second: steps as f64 * st.particles.len() as f64 / secs,
                physics_particle_steps_per_second: steps as f64 * st.particles.len() as f64 / physics,
                physics_share: physics / secs,
                steps,
                clicked_at: test.clicked_at.map(|p| [p.x, p.y]),
                inspected_grain: ins.map(|i| i.grain),
                inspector_error: ins.and_then(|i| (!i.row.error.is_empty()).then(|| i.row.error.clone())),
                inspector_members: ins.map_or(0, |i| i.members.len()),
                tensors_finite: ins.and_then(|i| i.tensors.as_ref()).is_some_and(|t| t.all_finite()),
                colour_span: lab.binned.span,
                screenshot: saved.as_ref().and_then(|r| r.as_ref().ok()).map(|p| p.display().to_string()),
                recording: test.recording.as_ref().map(|p| p.display().to_string()),
                screenshot_error: match saved {
                    Some(Err(e)) => Some(e),
                    None => Some("no screenshot within 600 frames".into()),
                    _ => None,
                },
                reset_frames_while_building: 0,
                reset_step: None,
                reset_particles: None,
            };
            test.report = Some(report);
            lab.pending.push(LabAction::Reset);
            test.phase = Phase::Resetting { frames: 0, seen_loading: false };
        }
        Phase::Resetting { frames, seen_loading } => {
            let loading = lab.loading.is_some();
            let done = (seen_loading && !loading) || frames > 20_000;
            if !done {
                test.phase = Phase::Resetting { frames: frames + u32::from(loading), seen_loading: seen_loading || loading };
                return;
            }
            let mut report = test.report.clone().expect("made before the reset");
            report.reset_frames_while_building = frames;
            report.reset_step = (!loading).then_some(st.step);
            report.reset_particles = (!loading).then_some(st.particles.len());
            let json = serde_json::to_string_pretty(&report).expect("a plain report");
            let path = test.dir.join("selftest.json");
            if let Err(e) = write_atomic(&path, json.as_bytes()) {
                error!("{}: {e}", path.display());
                exit.write(AppExit::error());
            } else {
                exit.write(AppExit::Success);
            }
        }
    }
}
