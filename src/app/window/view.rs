//! The 3-D world of the lab, mirrored from the core's state.
//!
//! - Grains: one entity per particle, all sharing one sphere mesh; their colour is one of
//!   [`COLOUR_BINS`] shared materials (plus two for the inspector's highlight), so Bevy draws
//!   each bin as one instanced batch.
//! - Lines (gizmos, redrawn each frame): walls, bonds, bonds that broke in the last output
//!   interval, the contact force network in three widths by |f_n| tercile, membrane springs,
//!   and the clipping slab.
//! - The camera orbits a focus point (left drag: rotate, right drag: pan, wheel: zoom); input
//!   over the egui panels is ignored. The view's frame maps the core's z-up metres onto
//!   Bevy's y-up units: (x, y, z) ↦ s·(x, z, −y), with s chosen so the scene spans ~10 units.

use bevy::camera::Projection;
use bevy::core_pipeline::tonemapping::Tonemapping;
use bevy::input::mouse::{AccumulatedMouseMotion, AccumulatedMouseScroll};
use bevy::prelude::*;
use bevy::render::view::Msaa;
use bevy::window::PrimaryWindow;
use bevy_egui::input::EguiWantsInput;
use nalgebra::Vector3;

use super::fields::{COLOUR_BINS, bin_colour, bin_values, field_values};
use super::inspect::{inspect, pick_grain};
use super::{Colouring, Lab};
use crate::analysis::homogenisation::field::quantity;
use crate::app::recording::band_lines;
use crate::app::runner::DemSimulation;
use crate::dem::{SimState, WallShape};

/// One drawn particle.
#[derive(Component)]
pub struct Grain(pub usize);

/// The shared mesh and materials of the grains.
#[derive(Resource)]
pub struct GrainAssets {
    pub mesh: Handle<Mesh>,
    pub bins: Vec<Handle<StandardMaterial>>,
    /// The inspected grain.
    pub centre: Handle<StandardMaterial>,
    /// Boundary grains of the inspected REV.
    pub boundary: Handle<StandardMaterial>,
}

/// The map from the core's coordinates to the view's.
#[derive(Resource, Debug, Clone, Copy)]
pub struct ViewFrame {
    pub centre: Vector3<f64>,
    pub scale: f64,
    /// Step of the state the frame was fitted to (refitted on a new run).
    pub fitted_to: Option<u64>,
}

impl ViewFrame {
    /// Fits the bounding box of `st`'s particles into ~10 view units.
    pub fn fit(st: &SimState) -> Self {
        let p = &st.particles.position;
        let (mut lo, mut hi) = (Vector3::repeat(f64::INFINITY), Vector3::repeat(f64::NEG_INFINITY));
        for x in p.iter().filter(|x| x.iter().all(|v| v.is_finite())) {
            lo = lo.inf(x);
            hi = hi.sup(x);
        }
        if !(lo.x.is_finite() && hi.x.is_finite()) {
            return Self { centre: Vector3::zeros(), scale: 1.0, fitted_to: Some(st.step) };
        }
        let extent = (hi - lo).norm().max(st.particles.radius.iter().copied().fold(0.0, f64::max) * 4.0).max(1e-12);
        Self { centre: 0.5 * (lo + hi), scale: 10.0 / extent, fitted_to: Some(st.step) }
    }

    pub fn to_view(&self, x: &Vector3<f64>) -> Vec3 {
        let d = (x - self.centre) * self.scale;
        Vec3::new(d.x as f32, d.z as f32, -d.y as f32)
    }

    pub fn from_view(&self, v: Vec3) -> Vector3<f64> {
        Vector3::new(v.x as f64, -v.z as f64, v.y as f64) / self.scale + self.centre
    }

    /// A direction of the view in the core's frame.
    pub fn dir_from_view(&self, v: Vec3) -> Vector3<f64> {
        Vector3::new(v.x as f64, -v.z as f64, v.y as f64)
    }
}

/// The orbit camera's state.
#[derive(Resource, Debug, Clone, Copy)]
pub struct Orbit {
    pub focus: Vec3,
    pub distance: f32,
    /// rad about the view's vertical.
    pub yaw: f32,
    /// rad above the horizontal.
    pub pitch: f32,
}

impl Orbit {
    /// Looking along the plane-strain depth axis y (the core's +y is the view's −z), z up.
    pub const ALONG_DEPTH: Orbit = Orbit { focus: Vec3::ZERO, distance: 16.0, yaw: 0.0, pitch: 0.0 };

    pub fn transform(&self) -> Transform {
        let offset = Vec3::new(self.yaw.sin() * self.pitch.cos(), self.pitch.sin(), self.yaw.cos() * self.pitch.cos()) * self.distance;
        Transform::from_translation(self.focus + offset).looking_at(self.focus, Vec3::Y)
    }
}

/// Line widths of the contact force network, px, by tercile of |f_n|.
#[derive(Default, Reflect, GizmoConfigGroup)]
pub struct ForceThin;
#[derive(Default, Reflect, GizmoConfigGroup)]
pub struct ForceMid;
#[derive(Default, Reflect, GizmoConfigGroup)]
pub struct ForceThick;

pub fn add_gizmo_groups(app: &mut App) {
    app.init_gizmo_group::<ForceThin>().init_gizmo_group::<ForceMid>().init_gizmo_group::<ForceThick>();
    let mut store = app.world_mut().resource_mut::<GizmoConfigStore>();
    store.config_mut::<ForceThin>().0.line.width = 1.0;
    store.config_mut::<ForceMid>().0.line.width = 2.5;
    store.config_mut::<ForceThick>().0.line.width = 4.5;
}

pub fn setup(
    mut commands: Commands,
    mut egui_settings: ResMut<bevy_egui::EguiGlobalSettings>,
    mut meshes: ResMut<Assets<Mesh>>,
    mut materials: ResMut<Assets<StandardMaterial>>,
    sim: Res<DemSimulation>,
) {
    let mesh = meshes.add(Sphere::new(1.0).mesh().ico(1).expect("a level-1 icosphere"));
    let material = |c: [u8; 3]| StandardMaterial { base_color: Color::srgb_u8(c[0], c[1], c[2]), unlit: true, ..default() };
    let bins = (0..COLOUR_BINS).map(|k| materials.add(material(bin_colour(k)))).collect();
    let centre = materials.add(material([255, 0, 200]));
    let boundary = materials.add(material([250, 250, 250]));
    commands.insert_resource(GrainAssets { mesh, bins, centre, boundary });
    commands.insert_resource(ViewFrame::fit(&sim.0.state));
    let orbit = Orbit::ALONG_DEPTH;
    commands.insert_resource(orbit);
    commands.spawn((
        Camera3d::default(),
        Tonemapping::None,
        // Multisampling quadruples the fragment work; software renderers cannot afford it.
        Msaa::Off,
        bevy::render::view::NoIndirectDrawing,
        Projection::Perspective(PerspectiveProjection { near: 0.01, far: 1000.0, ..default() }),
        orbit.transform(),
    ));
    // egui draws through a camera of its own over the whole window, so the 3-D camera can
    // render only the free area between the panels.
    egui_settings.auto_create_primary_context = false;
    commands.spawn((
        bevy_egui::PrimaryEguiContext,
        Camera2d,
        bevy::camera::visibility::RenderLayers::none(),
        Camera {
            order: 1,
            output_mode: bevy::camera::CameraOutputMode::Write {
                blend_state: Some(bevy::render::render_resource::BlendState::ALPHA_BLENDING),
                clear_color: ClearColorConfig::None,
            },
            clear_color: ClearColorConfig::Custom(Color::NONE),
            ..default()
        },
    ));
}

/// Whether grain `i` is inside the clipping slab.
pub fn shown(lab: &Lab, st: &SimState, i: usize) -> bool {
    lab.clip.is_none_or(|(c, half)| (st.particles.position[i].y - c).abs() <= half)
}

/// The values the grains are coloured by now (the REV norm's last computed field, NaN for
/// grains it has no row for).
pub fn colour_values(lab: &Lab, st: &SimState) -> Vec<f64> {
    match lab.colouring {
        Colouring::Field(f) => field_values(f, st, &lab.reference_state),
        Colouring::RevNorm(name) => {
            let mut v = vec![f64::NAN; st.particles.len()];
            if let (Some((_, rows)), Ok(q)) = (&lab.rev_job.last, quantity(name)) {
                for r in rows {
                    if r.id < v.len() {
                        v[r.id] = (q.get)(r);
                    }
                }
            }
            v
        }
    }
}

/// One entity per particle; positions, sizes, colour bins and visibility from the state.
pub fn sync_grains(
    mut commands: Commands,
    mut lab: ResMut<Lab>,
    sim: Res<DemSimulation>,
    assets: Res<GrainAssets>,
    mut frame: ResMut<ViewFrame>,
    mut grains: Query<(Entity, &Grain, &mut Transform, &mut MeshMaterial3d<StandardMaterial>, &mut Visibility)>,
) {
    let st = &sim.0.state;
    let n = st.particles.len();
    if lab.dirty && frame.fitted_to.is_none_or(|s| s > st.step) {
        *frame = ViewFrame::fit(st);
    }
    let changed = sim.is_changed() || lab.dirty;
    if !changed {
        return;
    }
    let values = colour_values(&lab, st);
    lab.binned = bin_values(&values, lab.range);
    lab.dirty = false;
    let (centre, boundary): (Option<usize>, &[usize]) =
        lab.inspection.as_ref().map_or((None, &[][..]), |ins| (Some(ins.grain), &ins.boundary[..]));
    let material_of = |i: usize| {
        if Some(i) == centre {
            assets.centre.clone()
        } else if boundary.binary_search(&i).is_ok() {
            assets.boundary.clone()
        } else {
            assets.bins[lab.binned.bins.get(i).copied().unwrap_or(0) as usize].clone()
        }
    };
    let mut seen = vec![false; n];
    for (e, g, mut tf, mut mat, mut vis) in &mut grains {
        let i = g.0;
        if i >= n {
            commands.entity(e).despawn();
            continue;
        }
        seen[i] = true;
        let x = &st.particles.position[i];
        tf.translation = frame.to_view(x);
        tf.scale = Vec3::splat((st.particles.radius[i] * frame.scale) as f32);
        let m = material_of(i);
        if mat.0 != m {
            mat.0 = m;
        }
        let v = if shown(&lab, st, i) && x.iter().all(|c| c.is_finite()) { Visibility::Inherited } else { Visibility::Hidden };
        if *vis != v {
            *vis = v;
        }
    }
    for (i, _) in seen.iter().enumerate().filter(|(_, s)| !**s) {
        let x = &st.particles.position[i];
        commands.spawn((
            Grain(i),
            Mesh3d(assets.mesh.clone()),
            MeshMaterial3d(material_of(i)),
            Transform::from_translation(frame.to_view(x)).with_scale(Vec3::splat((st.particles.radius[i] * frame.scale) as f32)),
            if shown(&lab, st, i) { Visibility::Inherited } else { Visibility::Hidden },
        ));
    }
}

/// How long a broken bond stays drawn (red), steps.
pub const RECENT_BREAK_STEPS: u64 = 5000;

/// Walls, bonds, recent breaks, the contact force network, membrane springs, the slab.
pub fn draw_overlays(
    lab: Res<Lab>,
    sim: Res<DemSimulation>,
    frame: Res<ViewFrame>,
    mut gizmos: Gizmos,
    mut thin: Gizmos<ForceThin>,
    mut mid: Gizmos<ForceMid>,
    mut thick: Gizmos<ForceThick>,
) {
    let st = &sim.0.state;
    let p = &st.particles;
    let v = |x: &Vector3<f64>| frame.to_view(x);
    let (lo, hi) = bounds(st);
    if lab.show_walls {
        let wall_colour = Color::srgba(0.6, 0.75, 0.9, 0.8);
        for w in &st.walls {
            match &w.shape {
                WallShape::HalfSpace { normal } => {
                    // The plane's rectangle over the particles' bounding box.
                    let n = normal.normalize();
                    let (a, b) = plane_axes(&n);
                    let half = 0.5 * (hi - lo).norm();
                    let c = w.position + project_in_plane(&(0.5 * (lo + hi) - w.position), &n);
                    let corners = [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)].map(|(s, t)| c + a * (s * half) + b * (t * half));
                    for k in 0..4 {
                        gizmos.line(v(&corners[k]), v(&corners[(k + 1) % 4]), wall_colour);
                    }
                }
                WallShape::Cuboid { half_extents: h } => {
                    let s = frame.scale as f32;
                    let size = Vec3::new(h.x as f32, h.z as f32, h.y as f32) * 2.0 * s;
                    gizmos.cube(Transform::from_translation(v(&w.position)).with_scale(size), wall_colour);
                }
                WallShape::CylinderInside { radius } => {
                    for z in [lo.z, hi.z] {
                        let c = Vector3::new(w.position.x, w.position.y, z);
                        let iso = Isometry3d::new(v(&c), Quat::from_rotation_x(std::f32::consts::FRAC_PI_2));
                        gizmos.circle(iso, (*radius * frame.scale) as f32, wall_colour);
                    }
                }
            }
        }
    }
    let inside = |i: usize| super::view::shown(&lab, st, i);
    if lab.show_bonds {
        for b in &st.bonds.bonds {
            let (i, j) = (b.i as usize, b.j as usize);
            if inside(i) || inside(j) {
                gizmos.line(v(&p.position[i]), v(&p.position[j]), Color::srgb(0.95, 0.6, 0.2));
            }
        }
        // Bonds broken in the last RECENT_BREAK_STEPS steps flash red.
        let recent = st.time - RECENT_BREAK_STEPS as f64 * st.dt;
        for b in st.bonds.broken.iter().rev().take_while(|b| b.broken >= recent) {
            let (i, j) = (b.i as usize, b.j as usize);
            if i < p.len() && j < p.len() && (inside(i) || inside(j)) {
                gizmos.line(v(&p.position[i]), v(&p.position[j]), Color::srgb(1.0, 0.1, 0.1));
            }
        }
    }
    if lab.show_membrane {
        for m in &st.membranes {
            for s in &m.springs {
                let (a, b) = (s.a as usize, s.b as usize);
                if inside(a) || inside(b) {
                    gizmos.line(v(&p.position[a]), v(&p.position[b]), Color::srgba(0.8, 0.8, 0.8, 0.5));
                }
            }
        }
    }
    if lab.show_contacts {
        let touching: Vec<_> = st.pairs.iter().filter(|c| c.state.touching).collect();
        let mut f: Vec<f64> = touching.iter().map(|c| c.state.normal_force.abs()).collect();
        f.sort_by(f64::total_cmp);
        let (t1, t2) = (f.get(f.len() / 3).copied().unwrap_or(0.0), f.get(2 * f.len() / 3).copied().unwrap_or(0.0));
        let colour = Color::srgb(0.2, 0.9, 1.0);
        for c in touching {
            let (i, j) = (c.i as usize, c.j as usize);
            if !(inside(i) || inside(j)) {
                continue;
            }
            let (a, b) = (v(&p.position[i]), v(&p.position[j]));
            let fn_ = c.state.normal_force.abs();
            if fn_ >= t2 {
                thick.line(a, b, colour);
            } else if fn_ >= t1 {
                mid.line(a, b, colour);
            } else {
                thin.line(a, b, colour);
            }
        }
    }
    if let Some((_, Ok(band))) = &lab.band_job.last {
        // The band's mid-plane and half-maximum planes, as the recording logs them.
        let orange = Color::srgba(1.0, 0.6, 0.1, 0.95);
        for (k, [a, b]) in band_lines(band, st).iter().enumerate() {
            gizmos.line(v(a), v(b), if k == 0 { orange } else { orange.with_alpha(0.5) });
        }
    }
    if let Some((c, half)) = lab.clip {
        let colour = Color::srgba(1.0, 1.0, 0.3, 0.6);
        for y in [c - half, c + half] {
            let corners = [(lo.x, lo.z), (hi.x, lo.z), (hi.x, hi.z), (lo.x, hi.z)].map(|(x, z)| Vector3::new(x, y, z));
            for k in 0..4 {
                gizmos.line(v(&corners[k]), v(&corners[(k + 1) % 4]), colour);
            }
        }
    }
}

fn bounds(st: &SimState) -> (Vector3<f64>, Vector3<f64>) {
    let (mut lo, mut hi) = (Vector3::repeat(f64::INFINITY), Vector3::repeat(f64::NEG_INFINITY));
    for x in st.particles.position.iter().filter(|x| x.iter().all(|v| v.is_finite())) {
        lo = lo.inf(x);
        hi = hi.sup(x);
    }
    if !lo.x.is_finite() { (Vector3::zeros(), Vector3::zeros()) } else { (lo, hi) }
}

fn plane_axes(n: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let helper = if n.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
    let a = n.cross(&helper).normalize();
    (a, n.cross(&a))
}

fn project_in_plane(d: &Vector3<f64>, n: &Vector3<f64>) -> Vector3<f64> {
    d - n * n.dot(d)
}

/// Left drag rotates, right drag pans, the wheel zooms; nothing while egui has the pointer.
pub fn orbit_camera(
    mut orbit: ResMut<Orbit>,
    buttons: Res<ButtonInput<MouseButton>>,
    motion: Res<AccumulatedMouseMotion>,
    scroll: Res<AccumulatedMouseScroll>,
    egui: Res<EguiWantsInput>,
    mut camera: Query<&mut Transform, With<Camera3d>>,
) {
    let over_ui = egui.wants_pointer_input() || egui.is_pointer_over_area();
    if !over_ui {
        let d = motion.delta;
        if buttons.pressed(MouseButton::Left) && d != Vec2::ZERO {
            orbit.yaw -= d.x * 0.008;
            orbit.pitch = (orbit.pitch + d.y * 0.008).clamp(-1.55, 1.55);
        }
        if buttons.pressed(MouseButton::Right) && d != Vec2::ZERO {
            let t = orbit.transform();
            let k = orbit.distance * 0.0015;
            orbit.focus += (-t.right() * d.x + t.up() * d.y) * k;
        }
        if scroll.delta.y != 0.0 {
            orbit.distance = (orbit.distance * (1.0 - 0.1 * scroll.delta.y.signum())).clamp(0.5, 500.0);
        }
    }
    if orbit.is_changed()
        && let Ok(mut tf) = camera.single_mut()
    {
        *tf = orbit.transform();
    }
}

/// A left click (press without a drag) on a grain inspects its REV.
pub fn pick_on_click(
    mut lab: ResMut<Lab>,
    sim: Res<DemSimulation>,
    frame: Res<ViewFrame>,
    buttons: Res<ButtonInput<MouseButton>>,
    egui: Res<EguiWantsInput>,
    window: Query<&Window, With<PrimaryWindow>>,
    camera: Query<(&Camera, &GlobalTransform), With<Camera3d>>,
) {
    if !buttons.just_pressed(MouseButton::Left) || egui.wants_pointer_input() || egui.is_pointer_over_area() {
        return;
    }
    let (Ok(window), Ok((camera, cam_tf))) = (window.single(), camera.single()) else { return };
    let Some(cursor) = window.cursor_position() else { return };
    let Ok(ray) = camera.viewport_to_world(cam_tf, cursor) else { return };
    let st = &sim.0.state;
    let origin = frame.from_view(ray.origin);
    let dir = frame.dir_from_view(*ray.direction);
    if let Some(g) = pick_grain(st, origin, dir, |i| shown(&lab, st, i)) {
        select(&mut lab, st, g);
    }
}

/// Inspects grain `g`'s REV at the lab's size.
pub fn select(lab: &mut Lab, st: &SimState, g: usize) {
    let ins = inspect(&lab.reference_state, st, g, lab.rev_size_d50);
    lab.inspection = Some(ins);
    lab.dirty = true;
}
