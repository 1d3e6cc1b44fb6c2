//! PNG charts drawn with `plotters` without system libraries: line charts (contact-law
//! curves, run time series, band profiles), field slices (grains as discs coloured by a
//! scalar) and polar histograms (rotation polarisation).
//!
//! plotters draws into an in-memory RGB buffer (`BitMapBackend::with_buffer`), its text goes
//! through `ab_glyph` with a bundled font and the PNG is encoded with `png`, so headless runs
//! on machines without freetype or fontconfig still produce identical figures.

use crate::io::atomic::write_atomic;
use plotters::coord::Shift;
use plotters::coord::ranged1d::{KeyPointHint, NoDefaultFormatting, ValueFormatter};
use plotters::coord::types::RangedCoordf64;
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::path::Path;

/// Bundled so text looks the same everywhere and no font lookup can fail at run time. The
/// path is relative to this file: the one line to change when the module moves.
const FONT_BYTES: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");
/// The family the bundled font is registered under with plotters (its default family).
const FAMILY: &str = "sans-serif";

/// Red, blue, green, orange, purple, black; cycled when a chart has more series.
const PALETTE: [[u8; 3]; 10] = [
    [214, 39, 40],
    [31, 90, 180],
    [44, 160, 44],
    [255, 127, 14],
    [148, 103, 189],
    [0, 0, 0],
    [140, 86, 75],
    [227, 119, 194],
    [23, 190, 207],
    [188, 189, 34],
];
const GRID: [u8; 3] = [222, 222, 222];
const LEGEND_EDGE: [u8; 3] = [120, 120, 120];
/// Below this the labels leave no room for data; above it the pixel buffer gets unreasonable.
const SIDES: std::ops::RangeInclusive<u32> = 200..=8192;

/// One curve of a chart.
pub struct Series {
    /// Legend text; an empty label keeps the series out of the legend.
    pub label: String,
    /// Points `(x, y)` joined in the given order; a non-finite point is skipped and breaks the line.
    pub points: Vec<(f64, f64)>,
    /// Draws the curve dashed, e.g. to set a reference law apart from measured data.
    pub dashed: bool,
}

/// A line chart: title, axis labels and any number of series sharing one pair of axes.
pub struct Chart {
    /// Text centred above the plot.
    pub title: String,
    /// Label under the x axis.
    pub x_label: String,
    /// Label left of the y axis, read bottom to top.
    pub y_label: String,
    /// Curves, coloured in order from a fixed palette.
    pub series: Vec<Series>,
}

/// Why a chart could not be produced.
#[derive(Debug, thiserror::Error)]
pub enum ChartError {
    /// The chart could not be drawn or encoded (no data, unusable size, ...).
    #[error("chart {path}: {reason}")]
    Render {
        /// File the chart was meant for (`<in-memory>` when it came from `render_png`).
        path: String,
        /// What made drawing impossible.
        reason: String,
    },
    /// The PNG could not be written or moved into place.
    #[error("chart {path}: {source}")]
    Io {
        /// File the chart was meant for.
        path: String,
        /// The underlying failure.
        #[source]
        source: std::io::Error,
    },
}

impl Chart {
    /// Renders to PNG bytes, width x height pixels.
    ///
    /// Errors name the path `<in-memory>`, as there is no file yet.
    pub fn render_png(&self, width: u32, height: u32) -> Result<Vec<u8>, ChartError> {
        let (rgb, _) = self.draw(width, height).map_err(in_memory)?;
        encode(&rgb, width, height).map_err(in_memory)
    }

    /// Writes atomically: render to `<path>.tmp` then rename onto `path`.
    ///
    /// The image is 900 x 600 pixels. Readers never see a half-written file, and a failure
    /// leaves any previous chart at `path` untouched.
    pub fn write_png(&self, path: &Path) -> Result<(), ChartError> {
        let shown = path.display().to_string();
        let bytes = self.render_png(900, 600).map_err(|e| match e {
            ChartError::Render { reason, .. } => ChartError::Render { path: shown.clone(), reason },
            other => other,
        })?;
        write_atomic(path, &bytes).map_err(|source| ChartError::Io { path: shown, source })
    }

    /// Draws the whole figure into RGB pixels; also returns the plot's data-to-pixel mapping
    /// (used to place the legend, and by tests to find lines).
    fn draw(&self, width: u32, height: u32) -> Result<(Vec<u8>, Frame), String> {
        check_size(width, height)?;
        let all = self.series.iter().flat_map(|s| &s.points);
        let pts: Vec<_> = all.filter(|p| finite(p)).collect();
        let (xr, yr) = (extent(pts.iter().map(|p| p.0)), extent(pts.iter().map(|p| p.1)));
        let (Some(xr), Some(yr)) = (xr, yr) else {
            return Err("no finite data points to plot".into());
        };
        let (w, h) = (i64::from(width), i64::from(height));
        // Tick density follows the axis length so labels never crowd, whatever the image size.
        let (xt, xl) = axis(xr, (w - 150) / 65).map_err(|e| format!("x axis: {e}"))?;
        let (yt, yl) = axis(yr, (h - 120) / 36).map_err(|e| format!("y axis: {e}"))?;
        let st = Style::new(width, height)?;
        let (pad, tick) = (st.px(12.0), st.px(5.0));
        // Margins come from the rendered labels so long tick labels never clip.
        let last_w = xl.last().map_or(0, |l| text_width(l, st.tick));
        let left = pad + st.desc_height(&self.y_label) + widest(&yl, st.tick) + 2 * tick;
        let right = width as i32 - 1 - (pad + last_w / 2).max(pad * 2);
        let top = pad + st.height(&self.title, st.title) + pad;
        let bottom = height as i32 - 1 - st.below_x_axis(&self.x_label);
        if right - left < 40 || bottom - top < 40 {
            return Err(format!("{width}x{height} px leaves no room for the plot"));
        }
        let f = Frame { rect: [left, top, right, bottom], x: (xt[0], xt[xt.len() - 1]), y: (yt[0], yt[yt.len() - 1]) };
        // Runs of finite points become separate polylines, so a gap in the data stays visible.
        let runs: Vec<Vec<Vec<(f64, f64)>>> =
            self.series.iter().map(|s| s.points.split(|p| !finite(p)).filter(|r| !r.is_empty()).map(<[_]>::to_vec).collect()).collect();
        let legend = self.legend_place(&st, &f, &runs)?;

        let mut rgb = vec![255; width as usize * height as usize * 3];
        {
            let root = BitMapBackend::with_buffer(&mut rgb, (width, height)).into_drawing_area();
            let mut chart = st.axes(&root, &f, (&xt, &xl), (&yt, &yl), (&self.x_label, &self.y_label), true)?;
            for (i, (series, runs)) in self.series.iter().zip(&runs).enumerate() {
                let style = rgb_colour(PALETTE[i % PALETTE.len()]).stroke_width(st.line_width());
                for run in runs {
                    if run.iter().all(|p| p == &run[0]) {
                        // A lone point (or a run of one repeated point) has no length: a dot.
                        chart.draw_series([Circle::new(run[0], st.px(2.5), style.filled())]).map_err(fail)?;
                    } else if series.dashed {
                        chart.draw_series([DashedPathElement::new(run.clone(), st.dash(), st.dash_gap(), style)]).map_err(fail)?;
                    } else {
                        chart.draw_series([PathElement::new(run.clone(), style)]).map_err(fail)?;
                    }
                }
                if !series.label.trim().is_empty() {
                    // The legend entry rides on an empty series, so it is there even without data.
                    let (dashed, (sample, gap, dash)) = (series.dashed, (st.px(32.0), st.dash_gap(), st.dash()));
                    let none = std::iter::empty::<PathElement<(f64, f64)>>();
                    chart.draw_series(none).map_err(fail)?.label(series.label.as_str()).legend(move |(x, y)| {
                        let ends = vec![(x, y), (x + sample, y)];
                        if dashed {
                            DashedPathElement::new(ends, dash, gap, style).into_dyn()
                        } else {
                            PathElement::new(ends, style).into_dyn()
                        }
                    });
                }
            }
            // Box over the data so curves running along the bounds don't hide it.
            f.draw_box(&root)?;
            if let Some((x, y)) = legend {
                let (pad, sample) = (st.px(8.0), st.px(32.0));
                chart
                    .configure_series_labels()
                    .position(SeriesLabelPosition::Coordinate(x, y))
                    .margin(pad)
                    .legend_area_size(sample + pad)
                    .label_font(st.font(st.tick).color(&BLACK))
                    .background_style(WHITE.filled())
                    .border_style(rgb_colour(LEGEND_EDGE))
                    .draw()
                    .map_err(fail)?;
            }
            st.text(&root, &self.title, st.title, ((left + right) / 2, pad), (HPos::Center, VPos::Top), false)?;
            root.present().map_err(fail)?;
        }
        Ok((rgb, f))
    }

    /// Top-left corner of the legend box, relative to the plot, or `None` without labelled
    /// series. Top-left is preferred; another inner corner wins only if it covers fewer curve
    /// samples, so e.g. a decaying time series, which starts top-left, is not hidden.
    fn legend_place(&self, st: &Style, f: &Frame, runs: &[Vec<Vec<(f64, f64)>>]) -> Result<Option<(i32, i32)>, String> {
        let labels: Vec<&str> = self.series.iter().map(|s| s.label.as_str()).filter(|l| !l.trim().is_empty()).collect();
        if labels.is_empty() {
            return Ok(None);
        }
        // The box plotters' legend draws: text block, sample area and margins.
        let mut block = MultiLineText::<(i32, i32), &str>::new((0, 0), st.font(st.tick));
        labels.iter().for_each(|l| block.push_line(*l));
        let (tw, th) = block.estimate_dimension().map_err(fail)?;
        let (pad, sample, m) = (st.px(8.0), st.px(32.0), st.px(10.0));
        let (lw, lh) = (tw + sample + pad + 2 * pad, th + 2 * pad);
        let [left, top, right, bottom] = f.rect;
        let (xs, ys) = ([m, right - left - m - lw], [m, bottom - top - m - lh]);
        let ink = |(x, y): (i32, i32)| {
            let inside = |p: (f64, f64)| {
                let (px, py) = (p.0 - f64::from(left), p.1 - f64::from(top));
                px >= f64::from(x) && px <= f64::from(x + lw) && py >= f64::from(y) && py <= f64::from(y + lh)
            };
            // Samples a pixel apart along every polyline: the curve length under the box.
            let along = |a: (f64, f64), b: (f64, f64)| {
                let n = (b.0 - a.0).hypot(b.1 - a.1).ceil().clamp(1.0, 1e5) as usize;
                (0..=n).map(move |k| (a.0 + (b.0 - a.0) * k as f64 / n as f64, a.1 + (b.1 - a.1) * k as f64 / n as f64))
            };
            let pixels = runs.iter().flatten().map(|run| run.iter().map(|&(x, y)| f.map(x, y)).collect::<Vec<_>>());
            pixels
                .map(|run| {
                    if run.len() == 1 {
                        usize::from(inside(run[0]))
                    } else {
                        run.windows(2).flat_map(|s| along(s[0], s[1])).filter(|&p| inside(p)).count()
                    }
                })
                .sum::<usize>()
        };
        let corners = ys.into_iter().flat_map(|y| xs.map(|x| (x, y)));
        Ok(corners.min_by_key(|&c| ink(c)))
    }
}

/// A render failure before there is a file: the path reads `<in-memory>`.
fn in_memory(reason: String) -> ChartError {
    ChartError::Render { path: "<in-memory>".into(), reason }
}

/// A plotters failure as a render reason.
fn fail(e: impl std::fmt::Display) -> String {
    format!("drawing failed: {e}")
}

fn check_size(width: u32, height: u32) -> Result<(), String> {
    if SIDES.contains(&width) && SIDES.contains(&height) { Ok(()) } else { Err(format!("size {width}x{height} px is outside {SIDES:?}")) }
}

/// PNG bytes (8-bit RGB) of a finished image.
fn encode(rgb: &[u8], width: u32, height: u32) -> Result<Vec<u8>, String> {
    let mut out = Vec::new();
    let mut encoder = png::Encoder::new(&mut out, width, height);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header().map_err(|e| e.to_string())?;
    let encoded = writer.write_image_data(rgb).and_then(|()| writer.finish());
    encoded.map_err(|e| format!("PNG encoding failed: {e}"))?;
    Ok(out)
}

fn rgb_colour([r, g, b]: [u8; 3]) -> RGBColor {
    RGBColor(r, g, b)
}

fn finite(p: &(f64, f64)) -> bool {
    p.0.is_finite() && p.1.is_finite()
}

/// Smallest and largest value, or `None` when there are none.
fn extent(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    values.fold(None, |acc, v| {
        let (lo, hi) = acc.unwrap_or((v, v));
        Some((lo.min(v), hi.max(v)))
    })
}

/// Registers the bundled font with plotters, once per process.
fn font_ready() -> Result<(), String> {
    static REGISTERED: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| plotters::style::register_font(FAMILY, FontStyle::Normal, FONT_BYTES).is_ok());
    if ok { Ok(()) } else { Err("the bundled font could not be loaded".into()) }
}

/// Width in pixels of `text` at font size `size`.
fn text_width(text: &str, size: f64) -> i32 {
    (FAMILY, size).into_font().box_size(text).map_or(0, |(w, _)| w as i32)
}

/// Width of the widest of `labels`.
fn widest(labels: &[String], size: f64) -> i32 {
    labels.iter().map(|l| text_width(l, size)).max().unwrap_or(0)
}

/// Sizes of one figure: tuned for 900x600 and scaled so small or large images keep the same
/// look.
struct Style {
    s: f64,
    title: f64,
    label: f64,
    tick: f64,
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;
type Cartesian = Cartesian2d<TickAxis, TickAxis>;

impl Style {
    fn new(width: u32, height: u32) -> Result<Style, String> {
        font_ready()?;
        let s = (f64::from(width.min(height)) / 600.0).clamp(0.6, 3.0);
        Ok(Style { s, title: 20.0 * s, label: 16.0 * s, tick: 14.0 * s })
    }

    fn px(&self, v: f64) -> i32 {
        (v * self.s).round() as i32
    }

    fn font(&self, size: f64) -> FontDesc<'static> {
        (FAMILY, size).into_font()
    }

    fn line_width(&self) -> u32 {
        self.px(2.2).max(1) as u32
    }

    fn dash(&self) -> i32 {
        self.px(10.0)
    }

    fn dash_gap(&self) -> i32 {
        self.px(6.0)
    }

    /// Height of a line of `text` (ascender to descender), 0 when there is no text.
    fn height(&self, text: &str, size: f64) -> i32 {
        if text.trim().is_empty() { 0 } else { size.ceil() as i32 }
    }

    /// Room for an axis description and the padding beside it, 0 without one.
    fn desc_height(&self, text: &str) -> i32 {
        let h = self.height(text, self.label);
        if h > 0 { h + self.px(12.0) } else { 0 }
    }

    /// From the x axis to the image's bottom edge: ticks, tick labels, description, padding.
    fn below_x_axis(&self, x_label: &str) -> i32 {
        let (pad, tick, gap) = (self.px(12.0), self.px(5.0), self.px(4.0));
        2 * tick + self.tick.ceil() as i32 + gap + self.height(x_label, self.label) + pad
    }

    /// Draws `text` with its `anchor` point at `at`; `rotated` turns it 90° anticlockwise, to
    /// read bottom to top, with the anchor taken in the text's own frame.
    fn text(&self, area: &Area, text: &str, size: f64, at: (i32, i32), anchor: (HPos, VPos), rotated: bool) -> Result<(), String> {
        if text.is_empty() {
            return Ok(());
        }
        // plotters' ab_glyph text puts the baseline half a size below the top of the layout
        // box, which lifts glyphs above the box: shift them back where the anchor says.
        let lift = size * if matches!(anchor.1, VPos::Center) { 0.22 } else { 0.14 };
        let (shift, transform) = if rotated { ((lift, 0.0), FontTransform::Rotate270) } else { ((0.0, lift), FontTransform::None) };
        let at = (at.0 + shift.0.round() as i32, at.1 + shift.1.round() as i32);
        let style = self.font(size).transform(transform).color(&BLACK).pos(Pos::new(anchor.0, anchor.1));
        area.draw(&Text::new(text, at, style)).map_err(fail)
    }

    /// Like [`Style::text`] centred at `at`, on a white box, for labels over coloured cells.
    fn boxed_text(&self, area: &Area, text: &str, size: f64, at: (i32, i32)) -> Result<(), String> {
        let (w, h) = (text_width(text, size) + 2, size.ceil() as i32);
        let corner = (at.0 - w / 2, at.1 - h / 2);
        area.draw(&Rectangle::new([corner, (corner.0 + w, corner.1 + h)], WHITE.filled())).map_err(fail)?;
        self.text(area, text, size, at, (HPos::Center, VPos::Center), false)
    }

    /// A plotters chart whose plot fills `f.rect` exactly, with the left and bottom axes, the
    /// ticks of `x` and `y` (values and labels) that lie in the frame, axis descriptions and,
    /// with `grid`, grid lines at the ticks.
    fn axes<'a, 'b>(
        &self,
        root: &'a Area<'b>,
        f: &Frame,
        x: (&[f64], &[String]),
        y: (&[f64], &[String]),
        (x_label, y_label): (&str, &str),
        grid: bool,
    ) -> Result<ChartContext<'a, BitMapBackend<'b>, Cartesian>, String> {
        let [left, top, right, bottom] = f.rect;
        let (w, h) = root.dim_in_pixel();
        let pad = self.px(12.0);
        let mut chart = ChartBuilder::on(root)
            .margin_left(pad)
            .margin_top(top)
            .margin_right(w as i32 - 1 - right)
            .margin_bottom(pad)
            .y_label_area_size(left - pad)
            .x_label_area_size(h as i32 - 1 - bottom - pad)
            .build_cartesian_2d(TickAxis::new(f.x, x), TickAxis::new(f.y, y))
            .map_err(fail)?;
        let mut mesh = chart.configure_mesh();
        mesh.disable_mesh()
            .axis_style(BLACK)
            .set_all_tick_mark_size(self.px(5.0))
            .label_style(self.font(self.tick).color(&BLACK))
            // Centres the y tick labels on their ticks (see `Style::text`).
            .y_label_offset((self.tick * 0.22).round() as i32)
            .axis_desc_style(self.font(self.label).color(&BLACK))
            .x_desc(x_label)
            .y_desc(y_label);
        mesh.draw().map_err(fail)?;
        if grid {
            // Grid lines at the inner ticks; those at the range ends would double the box.
            let (xs, ys) = (x.0.iter().filter(|t| f.x.0 < **t && **t < f.x.1), y.0.iter().filter(|t| f.y.0 < **t && **t < f.y.1));
            let lines = xs.map(|&t| [(t, f.y.0), (t, f.y.1)]).chain(ys.map(|&t| [(f.x.0, t), (f.x.1, t)]));
            chart.draw_series(lines.map(|ends| PathElement::new(ends, rgb_colour(GRID)))).map_err(fail)?;
        }
        Ok(chart)
    }
}

/// A linear axis whose ticks and tick labels come from [`axis`]; only the ticks inside its
/// range are drawn.
struct TickAxis {
    linear: RangedCoordf64,
    ticks: Vec<f64>,
    labels: Vec<String>,
}

impl TickAxis {
    fn new((lo, hi): (f64, f64), (ticks, labels): (&[f64], &[String])) -> TickAxis {
        let inside = ticks.iter().zip(labels).filter(|(t, _)| (lo..=hi).contains(*t));
        let (ticks, labels) = inside.map(|(t, l)| (*t, l.clone())).unzip();
        TickAxis { linear: (lo..hi).into(), ticks, labels }
    }
}

impl Ranged for TickAxis {
    type FormatOption = NoDefaultFormatting;
    type ValueType = f64;

    fn map(&self, value: &f64, limit: (i32, i32)) -> i32 {
        self.linear.map(value, limit)
    }

    /// The ticks as bold points (grid lines and labels), no light ones.
    fn key_points<Hint: KeyPointHint>(&self, hint: Hint) -> Vec<f64> {
        if hint.weight().allow_light_points() { Vec::new() } else { self.ticks.clone() }
    }

    fn range(&self) -> std::ops::Range<f64> {
        self.linear.range()
    }
}

impl ValueFormatter<f64> for TickAxis {
    fn format_ext(&self, value: &f64) -> String {
        let nearest = (0..self.ticks.len()).min_by(|&a, &b| (self.ticks[a] - value).abs().total_cmp(&(self.ticks[b] - value).abs()));
        nearest.map_or_else(String::new, |i| self.labels[i].clone())
    }
}

/// Pixel rectangle of the plot `[left, top, right, bottom]` (inclusive; the box lies just
/// outside it) and the data ranges it shows; range ends land on its edge pixels.
struct Frame {
    rect: [i32; 4],
    x: (f64, f64),
    y: (f64, f64),
}

impl Frame {
    /// Data to continuous pixel coordinates.
    fn map(&self, x: f64, y: f64) -> (f64, f64) {
        let [left, top, right, bottom] = self.rect.map(f64::from);
        let tx = (x - self.x.0) / (self.x.1 - self.x.0);
        let ty = (y - self.y.0) / (self.y.1 - self.y.0);
        (left + tx * (right - left), bottom - ty * (bottom - top))
    }

    /// The plot's box, one pixel outside the plot area so that its left and bottom edges are
    /// the axis lines plotters draws with the ticks.
    fn draw_box(&self, root: &Area) -> Result<(), String> {
        let [left, top, right, bottom] = self.rect;
        root.draw(&Rectangle::new([(left - 1, top - 1), (right + 1, bottom + 1)], BLACK)).map_err(fail)
    }

    /// The pixel plotters puts `(x, y)` on (its own mapping, so tests can find what it drew).
    fn pixel(&self, x: f64, y: f64) -> (i32, i32) {
        let [left, top, right, bottom] = self.rect;
        let (xs, ys) = (RangedCoordf64::from(self.x.0..self.x.1), RangedCoordf64::from(self.y.0..self.y.1));
        (xs.map(&x, (left, right)), ys.map(&y, (bottom, top)))
    }
}

/// Tick values and labels for a data range: padded ~5 %, then widened to whole 1-2-5 steps
/// (at most `max_steps` of them); the first and last tick are the axis bounds.
fn axis((min, max): (f64, f64), max_steps: i64) -> Result<(Vec<f64>, Vec<String>), String> {
    let (span, mag) = (max - min, min.abs().max(max.abs()));
    // A span within rounding noise counts as flat and gets ±10 % of the value (±1 at zero).
    let flat = span <= mag * 1e-12;
    let pad = if flat { 0.1 * mag } else { 0.05 * span };
    let pad = if pad > 0.0 { pad } else { 1.0 };
    // Overlaps, forces and times starting at zero should not get a negative stretch.
    let floor = if min >= 0.0 && !flat { 0.0 } else { f64::MIN };
    let (lo, hi) = ((min - pad).max(floor), max + pad);
    if !(hi - lo).is_finite() {
        return Err(format!("data range {min:e}..{max:e} is too wide to draw"));
    }
    // The finest 1-2-5 step whose widened range has at most `max_steps` steps: coarser steps
    // waste more of the plot on the widening.
    let max_steps = max_steps.clamp(3, 16) as f64;
    let exp0 = ((hi - lo) / max_steps).log10().floor() as i32;
    let bounds = |step: f64| ((lo / step).floor(), (hi / step).ceil());
    let fits = |&(e, m): &(i32, f64)| {
        let step = m * 10f64.powi(e);
        let (i_lo, i_hi) = bounds(step);
        step > 0.0 && step.is_finite() && i_hi - i_lo <= max_steps
    };
    let mut candidates = (0..9).map(|i| (exp0 + i / 3, [1.0, 2.0, 5.0][i as usize % 3]));
    let Some((exp, m)) = candidates.find(fits) else {
        return Err(format!("cannot place ticks on {min:e}..{max:e}"));
    };
    let step = m * 10f64.powi(exp);
    let (i_lo, i_hi) = bounds(step);
    let ticks: Vec<f64> = (0..=(i_hi - i_lo) as i64).map(|k| (i_lo + k as f64) * step).collect();
    let top = ticks.iter().fold(0.0f64, |a, t| a.max(t.abs()));
    let sci = top > 0.0 && !(1e-3..1e5).contains(&top);
    let labels = ticks.iter().map(|&t| format_tick(t, exp, sci)).collect();
    Ok((ticks, labels))
}

/// Shortest label that still tells neighbouring ticks (spaced `k·10^step_exp`) apart.
fn format_tick(v: f64, step_exp: i32, sci: bool) -> String {
    if v == 0.0 {
        return "0".into();
    }
    if !sci {
        return format!("{:.*}", (-step_exp).clamp(0, 15) as usize, v);
    }
    let e = v.abs().log10().floor() as i32;
    let text = format!("{:.*e}", (e - step_exp).clamp(0, 15) as usize, v);
    match text.split_once('e') {
        Some((mant, exp)) if mant.contains('.') => {
            format!("{}e{exp}", mant.trim_end_matches('0').trim_end_matches('.'))
        }
        _ => text,
    }
}
/// Viridis (matplotlib's perceptually uniform, colour-blind-safe map) at nine anchors.
const VIRIDIS: [[u8; 3]; 9] = [
    [68, 1, 84],
    [71, 44, 122],
    [59, 81, 139],
    [44, 113, 142],
    [33, 144, 141],
    [39, 173, 129],
    [92, 200, 99],
    [170, 220, 50],
    [253, 231, 37],
];
/// Grains whose value is not finite.
const NO_VALUE: [u8; 3] = [170, 170, 170];
/// Empty cells of a polar histogram: set apart from white paper and from the lowest count.
const EMPTY: [u8; 3] = [244, 244, 244];
/// Rings and spokes of a polar histogram.
const POLAR_GRID: [u8; 3] = [190, 190, 190];

/// Colour of `t` in [0, 1] on the map of field slices, polar histograms and recordings
/// (viridis, dark violet at 0 to yellow at 1, linear between nine anchors); `t` is clamped,
/// NaN reads as 0.
pub fn colour_map(t: f64) -> [u8; 3] {
    let t = if t.is_nan() { 0.0 } else { t.clamp(0.0, 1.0) };
    let x = t * (VIRIDIS.len() - 1) as f64;
    let i = (x.floor() as usize).min(VIRIDIS.len() - 2);
    let f = x - i as f64;
    let (a, b) = (VIRIDIS[i], VIRIDIS[i + 1]);
    std::array::from_fn(|k| (f64::from(a[k]) + (f64::from(b[k]) - f64::from(a[k])) * f).round() as u8)
}

/// A straight segment drawn over a field slice, in the slice's data coordinates; it is clipped
/// to the plot.
#[derive(Debug, Clone, PartialEq)]
pub struct SliceLine {
    /// One end.
    pub from: (f64, f64),
    /// The other end.
    pub to: (f64, f64),
    /// Draws the segment dashed (e.g. band edges, the centre line solid).
    pub dashed: bool,
    /// RGB colour; [`OVERLAY_RED`] stands out on every colour of the map.
    pub colour: [u8; 3],
}

/// Red of the line charts' palette, the default colour of overlays.
pub const OVERLAY_RED: [u8; 3] = PALETTE[0];

/// Orange of the palette: a second overlay (a crossing band).
pub const OVERLAY_ORANGE: [u8; 3] = PALETTE[3];

/// A field slice: grains in a plane drawn to scale (equal axes) as discs coloured by a scalar,
/// with a colour bar and straight overlay lines. Used for band maps (rotation, dissipated
/// energy) and for REV norm maps; coordinates and radii share one unit, which the axis labels
/// should name.
pub struct FieldSlice<'a> {
    /// Text centred above the plot.
    pub title: String,
    /// Label under the horizontal axis.
    pub x_label: String,
    /// Label left of the vertical axis.
    pub y_label: String,
    /// Label of the colour bar (the scalar and its unit).
    pub colour_label: String,
    /// Disc centres in the slice plane. A grain with a non-finite centre or radius is skipped.
    pub points: &'a [(f64, f64)],
    /// Disc radii, same unit as `points`, ≥ 0; discs smaller than a pixel are drawn as dots.
    pub radii: &'a [f64],
    /// The scalar of each grain; a non-finite value is drawn grey and ignored by the colour bar.
    pub values: &'a [f64],
    /// Segments drawn over the discs.
    pub lines: Vec<SliceLine>,
    /// The values the colour bar spans ([`ColourRange::ROBUST`] for maps of grain fields).
    pub range: ColourRange,
}

/// The values a colour bar spans; values beyond it take the colour of its nearer end.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ColourRange {
    /// From the smallest to the largest finite value.
    Full,
    /// Between two quantiles of the finite values, fractions in [0, 1] (linear interpolation
    /// between order statistics); the full range where they coincide. A few free rattlers
    /// with tens of radians of accumulated rotation cannot wash out the map.
    Percentiles { lo: f64, hi: f64 },
    /// Fixed ends (the caller's units).
    Fixed { lo: f64, hi: f64 },
}

impl ColourRange {
    /// The 2nd to the 98th percentile: the range of grain-field maps in the PNG charts, the
    /// recordings and the lab. On 1 400 grains it leaves 28 out at each end.
    pub const ROBUST: ColourRange = ColourRange::Percentiles { lo: 0.02, hi: 0.98 };

    /// The span of `values` (non-finite ones ignored); `None` when none is finite or a
    /// parameter is out of range. Also says whether values lie outside the span.
    pub fn of(&self, values: &[f64]) -> Option<((f64, f64), bool)> {
        let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
        v.sort_by(f64::total_cmp);
        let (first, last) = (*v.first()?, *v.last()?);
        let span = match *self {
            ColourRange::Full => (first, last),
            ColourRange::Percentiles { lo, hi } => {
                if !(0.0..=1.0).contains(&lo) || !(0.0..=1.0).contains(&hi) || lo >= hi {
                    return None;
                }
                let q = |p: f64| {
                    let x = p * (v.len() - 1) as f64;
                    let (i, f) = (x.floor() as usize, x - x.floor());
                    if i + 1 < v.len() { v[i] + (v[i + 1] - v[i]) * f } else { v[i] }
                };
                let (a, b) = (q(lo), q(hi));
                if b > a { (a, b) } else { (first, last) }
            }
            ColourRange::Fixed { lo, hi } => {
                if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                    return None;
                }
                (lo, hi)
            }
        };
        Some((span, first < span.0 || last > span.1))
    }
}

/// Renders grains in a plane as discs coloured by `values` (colour bar labelled
/// `colour_label`) with `lines` drawn over them, at the size [`FieldSlice::default_size`]
/// picks, without axis labels; see [`FieldSlice`] for the meaning of each argument.
pub fn render_field_slice(
    points_2d: &[(f64, f64)],
    radii: &[f64],
    values: &[f64],
    title: &str,
    colour_label: &str,
    lines: &[SliceLine],
) -> Result<Vec<u8>, ChartError> {
    let slice = FieldSlice {
        title: title.into(),
        x_label: String::new(),
        y_label: String::new(),
        colour_label: colour_label.into(),
        points: points_2d,
        radii,
        values,
        lines: lines.to_vec(),
        range: ColourRange::Full,
    };
    let (w, h) = slice.default_size();
    slice.render_png(w, h)
}

impl FieldSlice<'_> {
    /// Renders to PNG bytes, width x height pixels; the data keep equal axes and are centred.
    pub fn render_png(&self, width: u32, height: u32) -> Result<Vec<u8>, ChartError> {
        encode(&self.draw(width, height).map_err(in_memory)?.0, width, height).map_err(in_memory)
    }

    /// 900 px high, as wide as the data's aspect ratio needs (400 to 2400 px).
    pub fn default_size(&self) -> (u32, u32) {
        let (xs, ys) = self.extents().map_or((1.0, 1.0), |(x, y)| (x.1 - x.0, y.1 - y.0));
        let aspect = if xs > 0.0 && ys > 0.0 { xs / ys } else { 1.0 };
        ((760.0 * aspect + 320.0).clamp(400.0, 2400.0).round() as u32, 900)
    }

    fn drawable(&self, i: usize) -> bool {
        finite(&self.points[i]) && self.radii[i].is_finite() && self.radii[i] >= 0.0
    }

    /// Bounding box of the drawable discs, `None` if there are none.
    fn extents(&self) -> Option<((f64, f64), (f64, f64))> {
        let n = self.points.len().min(self.radii.len());
        let ids = (0..n).filter(|&i| self.drawable(i));
        let x = extent(ids.clone().flat_map(|i| [self.points[i].0 - self.radii[i], self.points[i].0 + self.radii[i]]))?;
        let y = extent(ids.flat_map(|i| [self.points[i].1 - self.radii[i], self.points[i].1 + self.radii[i]]))?;
        Some((x, y))
    }

    /// Draws the figure into RGB pixels; also returns the data-to-pixel mapping so tests can
    /// find grains.
    fn draw(&self, width: u32, height: u32) -> Result<(Vec<u8>, Frame), String> {
        check_size(width, height)?;
        let n = self.points.len();
        if self.radii.len() != n || self.values.len() != n {
            return Err(format!("points ({n}), radii ({}) and values ({}) differ in length", self.radii.len(), self.values.len()));
        }
        if n == 0 {
            return Err("no grains to draw".into());
        }
        let Some((xr, yr)) = self.extents() else {
            return Err("no grains with a finite position and radius ≥ 0".into());
        };
        let shown: Vec<f64> = (0..n).filter(|&i| self.drawable(i)).map(|i| self.values[i]).collect();
        let Some((vr, clipped)) = self.range.of(&shown) else {
            return Err(format!("no finite values to colour in the range {:?}", self.range));
        };
        let bar_label = match (clipped, self.range) {
            (true, ColourRange::Percentiles { lo, hi }) => {
                format!("{} [{:.0}–{:.0} % of grains]", self.colour_label, 100.0 * lo, 100.0 * hi)
            }
            _ => self.colour_label.clone(),
        };
        let (w, h) = (i64::from(width), i64::from(height));
        let st = Style::new(width, height)?;
        let bar = ColourBar::new(vr, &bar_label, (h - 120) / 36).map_err(|e| format!("colour bar: {e}"))?;
        let (xt, xl) = axis(xr, (w - 250) / 65).map_err(|e| format!("x axis: {e}"))?;
        let (yt, yl) = axis(yr, (h - 120) / 36).map_err(|e| format!("y axis: {e}"))?;
        let (pad, tick) = (st.px(12.0), st.px(5.0));
        let left = pad + st.desc_height(&self.y_label) + widest(&yl, st.tick) + 2 * tick;
        let bar_gap = (pad + widest(&xl, st.tick) / 2).max(pad * 2);
        let right = width as i32 - 1 - (bar_gap + bar.width(&st) + pad);
        let top = pad + st.height(&self.title, st.title) + pad;
        let bottom = height as i32 - 1 - st.below_x_axis(&self.x_label);
        if right - left < 40 || bottom - top < 40 {
            return Err(format!("{width}x{height} px leaves no room for the plot"));
        }
        // Equal axes: one scale (px per data unit) fits the padded data box into the plot.
        let span = |(lo, hi): (f64, f64)| (hi - lo) * 1.04;
        let (mut xs, mut ys) = (span(xr), span(yr));
        if xs <= 0.0 && ys <= 0.0 {
            (xs, ys) = (1.0, 1.0);
        }
        let (pw, ph) = (f64::from(right - left), f64::from(bottom - top));
        let k = (pw / xs).min(ph / ys);
        if !(k.is_finite() && k > 0.0) {
            return Err(format!("data range {xr:?} x {yr:?} is too wide or too narrow to draw"));
        }
        let (xc, yc) = ((xr.0 + xr.1) / 2.0, (yr.0 + yr.1) / 2.0);
        let (x0, y0) = (xc - pw / (2.0 * k), yc - ph / (2.0 * k));
        let f = Frame { rect: [left, top, right, bottom], x: (x0, x0 + pw / k), y: (y0, y0 + ph / k) };

        let mut rgb = vec![255; width as usize * height as usize * 3];
        {
            let root = BitMapBackend::with_buffer(&mut rgb, (width, height)).into_drawing_area();
            let mut chart = st.axes(&root, &f, (&xt, &xl), (&yt, &yl), (&self.x_label, &self.y_label), false)?;
            // Highest values last, so a band of large values is never hidden behind its neighbours.
            let key = |i: usize| if self.values[i].is_finite() { self.values[i] } else { f64::NEG_INFINITY };
            let mut order: Vec<usize> = (0..n).filter(|&i| self.drawable(i)).collect();
            order.sort_by(|&a, &b| key(a).total_cmp(&key(b)).then(a.cmp(&b)));
            for i in order {
                let v = self.values[i];
                let colour = if v.is_finite() { colour_map(bar.t(v)) } else { NO_VALUE };
                let (centre, r) = (f.pixel(self.points[i].0, self.points[i].1), (self.radii[i] * k).round() as i32);
                if r < 1 {
                    root.draw(&Pixel::new(centre, rgb_colour(colour))).map_err(fail)?;
                    continue;
                }
                root.draw(&Circle::new(centre, r, rgb_colour(colour).filled())).map_err(fail)?;
                if r >= 3 {
                    // A darker rim keeps touching grains distinguishable.
                    let rim = colour.map(|c| (f64::from(c) * 0.6).round() as u8);
                    root.draw(&Circle::new(centre, r, rgb_colour(rim))).map_err(fail)?;
                }
            }
            for line in &self.lines {
                let Some((a, b)) = clip(line.from, line.to, f.x, f.y) else { continue };
                let style = rgb_colour(line.colour).stroke_width(st.line_width());
                if line.dashed {
                    chart.draw_series([DashedPathElement::new([a, b], st.dash(), st.dash_gap(), style)]).map_err(fail)?;
                } else {
                    chart.draw_series([PathElement::new([a, b], style)]).map_err(fail)?;
                }
            }
            f.draw_box(&root)?;
            bar.draw(&st, &root, right + bar_gap, top, bottom)?;
            st.text(&root, &self.title, st.title, ((left + right) / 2, pad), (HPos::Center, VPos::Top), false)?;
            root.present().map_err(fail)?;
        }
        Ok((rgb, f))
    }
}

/// The part of the segment `a`–`b` inside the box `x` × `y` (Liang–Barsky), `None` if none
/// or if an end is not finite.
fn clip(a: (f64, f64), b: (f64, f64), x: (f64, f64), y: (f64, f64)) -> Option<((f64, f64), (f64, f64))> {
    if !(finite(&a) && finite(&b)) {
        return None;
    }
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for (p, q) in [(-dx, a.0 - x.0), (dx, x.1 - a.0), (-dy, a.1 - y.0), (dy, y.1 - a.1)] {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else if p < 0.0 {
            t0 = t0.max(q / p);
        } else {
            t1 = t1.min(q / p);
        }
    }
    let at = |t: f64| (a.0 + dx * t, a.1 + dy * t);
    (t0 <= t1).then(|| (at(t0), at(t1)))
}

/// A line from the centre of a polar histogram to its rim at a given angle, with a label.
#[derive(Debug, Clone, PartialEq)]
pub struct PolarMark {
    /// Angle, degrees anticlockwise from 0° at the right.
    pub angle_deg: f64,
    /// Text placed near the rim along the line.
    pub label: String,
    /// Draws the line dashed.
    pub dashed: bool,
}

/// A polar histogram: angle sectors (0° at the right, anticlockwise) times radial bins, each
/// cell coloured by its count (light grey when empty), with a colour bar. Fig 5.8 of the
/// thesis: angle = rotation-axis orientation, radius = rotation magnitude.
pub struct PolarHistogram {
    /// Text centred above the plot.
    pub title: String,
    /// The radial quantity and its unit, printed under the disc.
    pub radius_label: String,
    /// Label of the colour bar, e.g. `number of grains`.
    pub colour_label: String,
    /// Number of equal sectors over 0–360° (1 to 3600); sector `a` spans `[a, a + 1)·360°/angle_bins`.
    pub angle_bins: usize,
    /// Radial bin edges, strictly increasing, the first ≥ 0 (it is the inner hole's radius).
    pub radius_edges: Vec<f64>,
    /// Counts (≥ 0), sector-major: `counts[a * (radius_edges.len() - 1) + r]`.
    pub counts: Vec<f64>,
    /// Reference directions, e.g. the band's dip and strike.
    pub marks: Vec<PolarMark>,
}

impl PolarHistogram {
    /// Renders to PNG bytes, width x height pixels; the disc is as large as the room allows.
    pub fn render_png(&self, width: u32, height: u32) -> Result<Vec<u8>, ChartError> {
        encode(&self.draw(width, height).map_err(in_memory)?.0, width, height).map_err(in_memory)
    }

    fn check(&self) -> Result<f64, String> {
        let (na, e) = (self.angle_bins, &self.radius_edges);
        if !(1..=3600).contains(&na) {
            return Err(format!("angle_bins = {na} is outside 1..=3600"));
        }
        if e.len() < 2 || e.iter().any(|v| !v.is_finite()) || e[0] < 0.0 || e.windows(2).any(|p| p[1] <= p[0]) {
            return Err(format!("radius_edges {e:?} must be at least two finite, strictly increasing values, the first ≥ 0"));
        }
        let cells = na * (e.len() - 1);
        if self.counts.len() != cells {
            return Err(format!("counts has {} cells, angle_bins x radial bins = {cells}", self.counts.len()));
        }
        if let Some((i, c)) = self.counts.iter().enumerate().find(|(_, c)| !(c.is_finite() && **c >= 0.0)) {
            return Err(format!("counts[{i}] = {c} is not a finite count ≥ 0"));
        }
        let max = self.counts.iter().fold(0.0f64, |a, &c| a.max(c));
        if max <= 0.0 {
            return Err("no counts to plot (all cells are empty)".into());
        }
        Ok(max)
    }

    /// Draws the figure into RGB pixels; also returns the disc's centre pixel and its radius.
    fn draw(&self, width: u32, height: u32) -> Result<(Vec<u8>, Disc), String> {
        check_size(width, height)?;
        let max = self.check()?;
        let st = Style::new(width, height)?;
        let (pad, gap) = (st.px(12.0), st.px(4.0));
        let bar = ColourBar::new((0.0, max), &self.colour_label, (i64::from(height) - 120) / 36).map_err(|e| format!("colour bar: {e}"))?;
        let angle_size = st.tick;
        let angles: Vec<_> = (0..8).map(|k| (f64::from(k) * 45.0, format!("{}°", k * 45))).collect();
        let margin = angles.iter().map(|(_, t)| text_width(t, angle_size)).max().unwrap_or(0).max(angle_size.ceil() as i32) + gap;
        let left = pad + margin;
        let right = width as i32 - 1 - (pad + bar.width(&st) + pad + margin);
        let top = pad + st.height(&self.title, st.title) + pad + margin;
        let bottom = height as i32 - 1 - (pad + st.height(&self.radius_label, st.tick) + gap + margin);
        let radius = (right - left).min(bottom - top) / 2;
        if radius < 30 {
            return Err(format!("{width}x{height} px leaves no room for the plot"));
        }
        let (cx, cy) = ((left + right) / 2, (top + bottom) / 2);
        let e = &self.radius_edges;
        let (nr, r_out) = (e.len() - 1, e[e.len() - 1]);
        let sector = 360.0 / self.angle_bins as f64;
        // Pixel of polar data coordinates: degrees anticlockwise from the right, radial value.
        let at = |deg: f64, rho: f64| {
            let (r, a) = (f64::from(radius) * rho / r_out, deg.to_radians());
            (cx + (r * a.cos()).round() as i32, cy - (r * a.sin()).round() as i32)
        };
        let ring = |rho: f64| (f64::from(radius) * rho / r_out).round() as i32;

        let mut rgb = vec![255; width as usize * height as usize * 3];
        {
            let root = BitMapBackend::with_buffer(&mut rgb, (width, height)).into_drawing_area();
            root.draw(&Circle::new((cx, cy), radius, rgb_colour(EMPTY).filled())).map_err(fail)?;
            if e[0] > 0.0 {
                root.draw(&Circle::new((cx, cy), ring(e[0]), WHITE.filled())).map_err(fail)?;
            }
            // Each cell with a count is an annular sector: outer arc out, inner arc back. Arcs
            // get a vertex every 2° or less, so large discs stay round.
            for (cell, &c) in self.counts.iter().enumerate().filter(|(_, c)| **c > 0.0) {
                let (a, rb) = (cell / nr, cell % nr);
                let (a0, a1) = (a as f64 * sector, (a + 1) as f64 * sector);
                let steps = (sector / 2.0).ceil().max(1.0) as usize;
                let arc = |rho: f64| (0..=steps).map(move |j| at(a0 + (a1 - a0) * j as f64 / steps as f64, rho));
                let mut outline: Vec<_> = arc(e[rb + 1]).collect();
                outline.extend(arc(e[rb]).collect::<Vec<_>>().into_iter().rev());
                let colour = rgb_colour(colour_map(bar.t(c)));
                root.draw(&Polygon::new(outline, colour.filled())).map_err(fail)?;
            }
            let grid = rgb_colour(POLAR_GRID);
            for (deg, _) in &angles {
                root.draw(&PathElement::new(vec![at(*deg, e[0]), at(*deg, r_out)], grid)).map_err(fail)?;
            }
            let (rt, rl) = axis((0.0, r_out), 5).map_err(|e| format!("radial axis: {e}"))?;
            let rings: Vec<_> = rt.iter().zip(&rl).filter(|(t, _)| **t > e[0] && **t < r_out).collect();
            for (t, _) in &rings {
                root.draw(&Circle::new((cx, cy), ring(**t), grid)).map_err(fail)?;
            }
            for m in self.marks.iter().filter(|m| m.angle_deg.is_finite()) {
                let (ends, style) =
                    (vec![at(m.angle_deg, 0.0), at(m.angle_deg, r_out)], rgb_colour(OVERLAY_RED).stroke_width(st.line_width()));
                if m.dashed {
                    root.draw(&DashedPathElement::new(ends, st.dash(), st.dash_gap(), style)).map_err(fail)?;
                } else {
                    root.draw(&PathElement::new(ends, style)).map_err(fail)?;
                }
            }
            root.draw(&Circle::new((cx, cy), radius, BLACK)).map_err(fail)?;
            if e[0] > 0.0 {
                root.draw(&Circle::new((cx, cy), ring(e[0]), BLACK)).map_err(fail)?;
            }
            // Ring values along the 22.5° ray, mark labels near the rim, angles outside it.
            for (t, l) in &rings {
                st.boxed_text(&root, l, 12.0 * st.s, at(22.5, **t))?;
            }
            for m in self.marks.iter().filter(|m| m.angle_deg.is_finite() && !m.label.is_empty()) {
                st.boxed_text(&root, &m.label, 13.0 * st.s, at(m.angle_deg, 0.82 * r_out))?;
            }
            let outside = r_out * (1.0 + f64::from(margin + gap) / 2.0 / f64::from(radius));
            for (deg, label) in &angles {
                st.text(&root, label, angle_size, at(*deg, outside), (HPos::Center, VPos::Center), false)?;
            }
            bar.draw(&st, &root, right + margin + pad, cy - radius, cy + radius)?;
            st.text(&root, &self.title, st.title, (cx, pad), (HPos::Center, VPos::Top), false)?;
            st.text(&root, &self.radius_label, st.tick, (cx, cy + radius + margin), (HPos::Center, VPos::Top), false)?;
            root.present().map_err(fail)?;
        }
        Ok((rgb, ((cx, cy), radius)))
    }
}

/// Centre pixel and radius in pixels of a polar histogram's disc.
type Disc = ((i32, i32), i32);

/// A vertical colour bar with ticks, laid out before the plot (its width sets the right
/// margin) and drawn after it.
struct ColourBar {
    /// Value at the bottom and at the top of the bar (the outer ticks).
    lo: f64,
    hi: f64,
    ticks: Vec<f64>,
    labels: Vec<String>,
    label: String,
}

impl ColourBar {
    fn new(range: (f64, f64), label: &str, max_steps: i64) -> Result<ColourBar, String> {
        let (ticks, labels) = axis(range, max_steps)?;
        let (lo, hi) = (ticks[0], ticks[ticks.len() - 1]);
        Ok(ColourBar { lo, hi, ticks, labels, label: label.into() })
    }

    /// Position of `v` along the bar, 0 at the bottom, 1 at the top.
    fn t(&self, v: f64) -> f64 {
        (v - self.lo) / (self.hi - self.lo)
    }

    /// Pixels from the bar's left edge to the right end of its label.
    fn width(&self, st: &Style) -> i32 {
        st.px(18.0) + st.px(5.0) + st.px(4.0) + widest(&self.labels, st.tick) + st.px(10.0) + st.height(&self.label, st.label)
    }

    fn draw(&self, st: &Style, root: &Area, x0: i32, top: i32, bottom: i32) -> Result<(), String> {
        let (bar_w, tick, gap) = (st.px(18.0), st.px(5.0), st.px(4.0));
        let span = f64::from((bottom - top).max(1));
        for y in top..=bottom {
            let colour = rgb_colour(colour_map(f64::from(bottom - y) / span));
            root.draw(&PathElement::new(vec![(x0, y), (x0 + bar_w, y)], colour)).map_err(fail)?;
        }
        root.draw(&Rectangle::new([(x0, top), (x0 + bar_w, bottom)], BLACK)).map_err(fail)?;
        for (&t, label) in self.ticks.iter().zip(&self.labels) {
            let y = (f64::from(bottom) - self.t(t) * span).round() as i32;
            root.draw(&PathElement::new(vec![(x0 + bar_w, y), (x0 + bar_w + tick, y)], BLACK)).map_err(fail)?;
            st.text(root, label, st.tick, (x0 + bar_w + tick + gap, y), (HPos::Left, VPos::Center), false)?;
        }
        let x = x0 + bar_w + tick + gap + widest(&self.labels, st.tick) + st.px(10.0);
        st.text(root, &self.label, st.label, (x, (top + bottom) / 2), (HPos::Center, VPos::Top), true)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const WHITE_RGB: [u8; 3] = [255, 255, 255];

    fn chart(series: Vec<(Vec<(f64, f64)>, bool)>) -> Chart {
        let series = series.into_iter();
        let series = series.map(|(points, dashed)| Series { label: "s".into(), points, dashed });
        let (title, x_label, y_label) = ("t".into(), "x".into(), "y".into());
        Chart { title, x_label, y_label, series: series.collect() }
    }

    fn decode(bytes: &[u8]) -> (u32, u32, Vec<u8>) {
        let mut reader = png::Decoder::new(bytes).read_info().expect("PNG header");
        let mut buf = vec![0; reader.output_buffer_size()];
        let info = reader.next_frame(&mut buf).expect("PNG frame");
        assert_eq!(info.color_type, png::ColorType::Rgb);
        (info.width, info.height, buf)
    }

    fn pixel(rgb: &[u8], w: u32, (x, y): (i32, i32)) -> [u8; 3] {
        let i = (y as usize * w as usize + x as usize) * 3;
        [rgb[i], rgb[i + 1], rgb[i + 2]]
    }

    /// Every pixel of the half-open rectangle `[x0, y0, x1, y1]`.
    fn region(rgb: &[u8], w: u32, [x0, y0, x1, y1]: [i32; 4]) -> Vec<[u8; 3]> {
        (y0..y1).flat_map(|y| (x0..x1).map(move |x| (x, y))).map(|p| pixel(rgb, w, p)).collect()
    }

    #[test]
    fn png_has_signature_and_requested_size() {
        let bytes = chart(vec![(vec![(0.0, 1.0), (2.0, 3.0)], false)]).render_png(640, 480);
        let bytes = bytes.unwrap();
        assert!(bytes.starts_with(&[0x89, b'P', b'N', b'G', 0x0D, 0x0A, 0x1A, 0x0A]));
        let (w, h, _) = decode(&bytes);
        assert_eq!((w, h), (640, 480));
    }

    #[test]
    fn series_colour_lies_on_its_line() {
        let c = chart(vec![(vec![(0.0, 0.0), (1.0, 1.0)], false), (vec![(0.0, 1.0), (1.0, 0.0)], true)]);
        let (_, frame) = c.draw(900, 600).unwrap();
        let (_, _, rgb) = decode(&c.render_png(900, 600).unwrap());
        let at = |x: f64, y: f64| pixel(&rgb, 900, frame.pixel(x, y));
        // Rising solid line, away from the crossing and the legend.
        assert_eq!(at(0.7, 0.7), PALETTE[0]);
        // Falling dashed line: some samples along it lie in a dash, some in a gap.
        let along: Vec<_> = (0..200).map(|k| at(0.55 + k as f64 * 0.002, 0.45 - k as f64 * 0.002)).collect();
        assert!(along.contains(&PALETTE[1]));
        assert!(along.iter().any(|&p| p != PALETTE[1]));
    }

    #[test]
    fn non_finite_points_are_skipped_and_break_the_line() {
        let pts = vec![(0.0, 0.0), (0.3, 0.3), (f64::NAN, 0.5), (0.7, 0.7), (1.0, 1.0), (0.5, f64::INFINITY)];
        let c = chart(vec![(pts, false)]);
        let (_, frame) = c.draw(900, 600).unwrap();
        let (_, _, rgb) = decode(&c.render_png(900, 600).unwrap());
        let at = |x: f64, y: f64| pixel(&rgb, 900, frame.pixel(x, y));
        assert_eq!(at(0.2, 0.2), PALETTE[0]);
        assert_eq!(at(0.85, 0.85), PALETTE[0]);
        // Nothing joins (0.3, 0.3) to (0.7, 0.7) across the NaN.
        assert!((0..40).all(|k| at(0.4 + k as f64 * 0.005, 0.4 + k as f64 * 0.005) != PALETTE[0]));
    }

    #[test]
    fn text_is_drawn_with_the_bundled_font() {
        let mut c = chart(vec![(vec![(0.0, 1.0), (2.0, 3.0)], false)]);
        c.title = "A title in the bundled font".into();
        let (rgb, frame) = c.draw(900, 600).unwrap();
        let [left, top, right, bottom] = frame.rect;
        let dark = |r: [i32; 4]| region(&rgb, 900, r).iter().filter(|p| p.iter().all(|&c| c < 100)).count();
        // Title above the plot, tick labels left of it and under it, axis descriptions beyond.
        assert!(dark([left, 0, right, top]) > 100, "title");
        assert!(dark([0, top, left - 8, bottom]) > 100, "y tick labels");
        assert!(dark([left, bottom + 8, right, 600]) > 100, "x tick labels");
    }

    #[test]
    fn legend_lists_only_labelled_series() {
        let edge = |c: &Chart| {
            let (rgb, frame) = c.draw(900, 600).unwrap();
            let [left, top, right, bottom] = frame.rect;
            region(&rgb, 900, [left + 1, top + 1, right, bottom]).iter().filter(|&&p| p == LEGEND_EDGE).count()
        };
        let mut c = chart(vec![(vec![(0.0, 0.0), (1.0, 1.0)], false), (vec![(0.0, 1.0), (1.0, 0.0)], true)]);
        assert!(edge(&c) > 100, "a legend box for labelled series");
        c.series.iter_mut().for_each(|s| s.label = " ".into());
        assert_eq!(edge(&c), 0, "no legend without labels");
        // The legend prefers the top-left corner, unless a curve runs through it there.
        let frame = Frame { rect: [100, 50, 800, 500], x: (0.0, 1.0), y: (0.0, 1.0) };
        let st = Style::new(900, 600).unwrap();
        let rising = chart(vec![(vec![(0.0, 0.0), (1.0, 1.0)], false)]);
        let corner = rising.legend_place(&st, &frame, &[vec![rising.series[0].points.clone()]]).unwrap();
        assert_eq!(corner, Some((st.px(10.0), st.px(10.0))));
        let c = chart(vec![(vec![(0.0, 1.0), (1.0, 0.0)], false)]);
        let corner = c.legend_place(&st, &frame, &[vec![c.series[0].points.clone()]]).unwrap();
        assert_ne!(corner, Some((st.px(10.0), st.px(10.0))), "a falling curve starts top-left");
    }

    #[test]
    fn empty_chart_and_bad_size_are_render_errors() {
        let nan = vec![(f64::NAN, 1.0), (0.0, f64::INFINITY)];
        for c in [chart(vec![]), chart(vec![(nan, false)])] {
            match c.render_png(900, 600) {
                Err(ChartError::Render { reason, .. }) => {
                    assert!(reason.contains("no finite data"))
                }
                other => panic!("expected a render error, got {:?}", other.map(|b| b.len())),
            }
        }
        let one = chart(vec![(vec![(0.0, 1.0)], false)]);
        for (w, h) in [(199, 600), (100, 600), (900, 100), (8193, 600)] {
            assert!(matches!(one.render_png(w, h), Err(ChartError::Render { .. })), "{w}x{h}");
        }
    }

    #[test]
    fn degenerate_and_extreme_ranges_render() {
        for pts in [vec![(2.0, 3.0), (2.0, 3.0)], vec![(0.0, 0.0)], vec![(-1e-300, 5.0), (1e-300, 5.0)]] {
            let bytes = chart(vec![(pts, false)]).render_png(300, 200).unwrap();
            let (w, h, _) = decode(&bytes);
            assert_eq!((w, h), (300, 200));
        }
        // Must not panic; refusing is fine.
        let _ = chart(vec![(vec![(-f64::MAX, 0.0), (f64::MAX, 1.0)], true)]).render_png(900, 600);
    }

    #[test]
    fn ticks_use_nice_steps_and_compact_labels() {
        let a = axis((0.0, 1.5e-4), 8).unwrap().1;
        assert!(a.contains(&"1e-4".into()) && a.contains(&"1.2e-4".into()), "{a:?}");
        let b = axis((0.0, 1.0), 8).unwrap().1;
        assert_eq!(b, ["0", "0.2", "0.4", "0.6", "0.8", "1.0", "1.2"]);
        let c = axis((-250.0, 2.5e5), 6).unwrap().1;
        assert_eq!((c[0].as_str(), c[2].as_str()), ("-1e5", "1e5"));
    }

    #[test]
    fn colour_map_runs_from_violet_to_yellow() {
        assert_eq!(colour_map(0.0), VIRIDIS[0]);
        assert_eq!(colour_map(1.0), VIRIDIS[8]);
        assert_eq!(colour_map(0.5), VIRIDIS[4]);
        assert_eq!((colour_map(-3.0), colour_map(7.0), colour_map(f64::NAN)), (VIRIDIS[0], VIRIDIS[8], VIRIDIS[0]));
        // Luminance (green channel) rises monotonically along viridis.
        let g: Vec<u8> = (0..=100).map(|k| colour_map(f64::from(k) / 100.0)[1]).collect();
        assert!(g.windows(2).all(|p| p[1] >= p[0]), "{g:?}");
    }

    fn slice<'a>(points: &'a [(f64, f64)], radii: &'a [f64], values: &'a [f64], lines: Vec<SliceLine>) -> FieldSlice<'a> {
        let (title, x_label, y_label, colour_label) = ("t".into(), "x (mm)".into(), "z (mm)".into(), "v".into());
        FieldSlice { title, x_label, y_label, colour_label, points, radii, values, lines, range: ColourRange::Full }
    }

    #[test]
    fn field_slice_draws_discs_in_their_colours_and_lines_over_them() {
        let points = [(0.0, 0.0), (4.0, 0.0), (8.0, 6.0)];
        let (radii, values) = ([1.5, 1.5, 1.5], [0.0, 0.5, 1.0]);
        let line = SliceLine { from: (0.0, 3.0), to: (8.0, 3.0), dashed: false, colour: OVERLAY_RED };
        let slice = slice(&points, &radii, &values, vec![line]);
        let (_, frame) = slice.draw(700, 600).unwrap();
        let (w, h, rgb) = decode(&slice.render_png(700, 600).unwrap());
        assert_eq!((w, h), (700, 600));
        let at = |x: f64, y: f64| pixel(&rgb, w, frame.pixel(x, y));
        // The colour bar starts at 0 (data ≥ 0), so the zero value is the map's first colour;
        // the others get ever greener (brighter) colours.
        assert_eq!(at(0.0, 0.0), VIRIDIS[0]);
        let (mid, top) = (at(4.0, 0.0), at(8.0, 6.0));
        assert!(VIRIDIS[0][1] < mid[1] && mid[1] < top[1], "{mid:?} {top:?}");
        // Equal axes: one data unit spans as many pixels across as up, and a disc is as wide
        // as it is high (the same colour at r·scale from its centre on both axes).
        let kx = f64::from(frame.rect[2] - frame.rect[0]) / (frame.x.1 - frame.x.0);
        let ky = f64::from(frame.rect[3] - frame.rect[1]) / (frame.y.1 - frame.y.0);
        assert!((kx - ky).abs() < 1e-9 * kx, "{kx} {ky}");
        let (cx, cy) = frame.pixel(8.0, 6.0);
        let r = (1.5 * kx).round() as i32;
        for d in [r - 4, r - 1, r + 2] {
            assert_eq!(pixel(&rgb, w, (cx + d, cy)), pixel(&rgb, w, (cx, cy - d)), "{d}");
            assert_eq!(pixel(&rgb, w, (cx - d, cy)), pixel(&rgb, w, (cx, cy + d)), "{d}");
        }
        assert_eq!(pixel(&rgb, w, (cx + r + 2, cy)), WHITE_RGB);
        assert_eq!(at(2.0, 5.0), WHITE_RGB);
        assert_eq!(at(6.0, 3.0), OVERLAY_RED);
    }

    #[test]
    fn robust_range_leaves_out_a_few_rattlers() {
        // 1 000 grains uniform in [0, 1] and three rattlers at 30–75 (rad): the 2nd and 98th
        // percentiles of the 1 003 finite values lie at (n − 1)·p = 20.04 and 981.96,
        // i.e. 0.02006 and 0.98294 (spacing 1/999).
        let mut v: Vec<f64> = (0..1000).map(|k| f64::from(k) / 999.0).collect();
        v.extend([40.0, 75.0, f64::NAN, 30.0]);
        let ((lo, hi), clipped) = ColourRange::ROBUST.of(&v).unwrap();
        assert!(clipped && (lo - 20.04 / 999.0).abs() < 1e-12 && (hi - 981.96 / 999.0).abs() < 1e-12, "{lo} {hi}");
        assert_eq!(ColourRange::Full.of(&v), Some(((0.0, 75.0), false)));
        // Coinciding quantiles (most grains at rest) fall back to the full range.
        let rest = [vec![0.0; 99], vec![2.0]].concat();
        assert_eq!(ColourRange::ROBUST.of(&rest), Some(((0.0, 2.0), false)));
        assert_eq!(ColourRange::Fixed { lo: 1.0, hi: 1.0 }.of(&v), None);
        assert_eq!(ColourRange::Percentiles { lo: 0.5, hi: 1.5 }.of(&v), None);
        // Drawn: a grain at the median takes a middle colour, not the map's first as it would
        // on the full range (0.5 / 75 of the way up).
        let points: Vec<(f64, f64)> = (0..v.len()).map(|k| ((k % 40) as f64 * 3.0, (k / 40) as f64 * 3.0)).collect();
        let radii = vec![1.5; v.len()];
        let mut s = slice(&points, &radii, &v, vec![]);
        s.range = ColourRange::ROBUST;
        let (rgb, frame) = s.draw(900, 900).unwrap();
        let mid = pixel(&rgb, 900, frame.pixel(points[500].0, points[500].1));
        let expected = colour_map(ColourBar::new((lo, hi), "v", (900 - 120) / 36).unwrap().t(v[500]));
        assert_eq!(mid, expected);
        assert!(mid[1] > VIRIDIS[3][1], "{mid:?}");
        let rattler = pixel(&rgb, 900, frame.pixel(points[1001].0, points[1001].1));
        assert_eq!(rattler, VIRIDIS[8], "a rattler takes the top colour");
    }

    #[test]
    fn field_slice_draws_non_finite_values_grey_and_keeps_them_out_of_the_bar() {
        let points = [(0.0, 0.0), (4.0, 0.0), (8.0, 0.0)];
        let (radii, values) = ([1.5, 1.5, 1.5], [0.0, f64::NAN, 1.0]);
        let slice = slice(&points, &radii, &values, vec![]);
        let (rgb, frame) = slice.draw(700, 600).unwrap();
        let at = |x: f64, y: f64| pixel(&rgb, 700, frame.pixel(x, y));
        assert_eq!(at(4.0, 0.0), NO_VALUE);
        // The bar spans 0..1 (its top tick just above 1), so the value 1 is near the top colour.
        assert_eq!(at(0.0, 0.0), VIRIDIS[0]);
        assert!(at(8.0, 0.0)[1] > 180, "{:?}", at(8.0, 0.0));
    }

    #[test]
    fn field_slice_default_size_follows_the_aspect_ratio() {
        let points = [(0.0, 0.0), (10.0, 20.0)];
        let bytes = render_field_slice(&points, &[0.0, 0.0], &[1.0, 2.0], "t", "v", &[]).unwrap();
        // 760 px of plot height for 20 units, so 380 px for 10, plus 320 px of margins.
        assert_eq!(decode(&bytes).0, 700);
        assert_eq!(decode(&bytes).1, 900);
    }

    #[test]
    fn field_slice_fails_cleanly_on_unusable_input() {
        let p = [(0.0, 0.0), (1.0, 1.0)];
        type Case<'a> = (&'a [(f64, f64)], &'a [f64], &'a [f64], &'a str);
        let cases: [Case; 4] = [
            (&[], &[], &[], "no grains"),
            (&p, &[0.1], &[1.0, 2.0], "differ in length"),
            (&p, &[0.1, 0.1], &[f64::NAN, f64::INFINITY], "no finite values"),
            (&[(f64::NAN, 0.0), (0.0, 0.0)], &[0.1, -1.0], &[1.0, 2.0], "no grains with a finite position"),
        ];
        for (points, radii, values, why) in cases {
            match render_field_slice(points, radii, values, "t", "v", &[]) {
                Err(ChartError::Render { reason, .. }) => assert!(reason.contains(why), "{reason}"),
                other => panic!("expected a render error ({why}), got {:?}", other.map(|b| b.len())),
            }
        }
        let s = slice(&p, &[0.1, 0.1], &[1.0, 2.0], vec![]);
        assert!(matches!(s.render_png(100, 600), Err(ChartError::Render { .. })));
    }

    #[test]
    fn overlay_lines_are_clipped_to_the_box() {
        let clipped = clip((-10.0, 0.5), (10.0, 0.5), (0.0, 1.0), (0.0, 1.0));
        assert_eq!(clipped, Some(((0.0, 0.5), (1.0, 0.5))));
        assert_eq!(clip((-2.0, 2.0), (-1.0, 3.0), (0.0, 1.0), (0.0, 1.0)), None);
        assert_eq!(clip((f64::NAN, 0.0), (1.0, 1.0), (0.0, 1.0), (0.0, 1.0)), None);
    }

    fn polar(counts: Vec<f64>) -> PolarHistogram {
        PolarHistogram {
            title: "t".into(),
            radius_label: "r".into(),
            colour_label: "n".into(),
            angle_bins: 8,
            radius_edges: vec![0.0, 1.0, 2.0],
            counts,
            marks: vec![PolarMark { angle_deg: 0.0, label: "dip".into(), dashed: false }],
        }
    }

    #[test]
    fn polar_histogram_colours_the_cells_that_hold_counts() {
        // Only sector 2 (90°–135°, anticlockwise from the right), outer ring (radius 1–2),
        // holds grains.
        let mut counts = vec![0.0; 16];
        counts[2 * 2 + 1] = 7.0;
        let chart = polar(counts);
        let (_, ((cx, cy), r)) = chart.draw(800, 720).unwrap();
        let (w, h, rgb) = decode(&chart.render_png(800, 720).unwrap());
        assert_eq!((w, h), (800, 720));
        let at = |deg: f64, frac: f64| {
            let (dx, dy) = (frac * f64::from(r) * deg.to_radians().cos(), frac * f64::from(r) * deg.to_radians().sin());
            pixel(&rgb, w, (cx + dx.round() as i32, cy - dy.round() as i32))
        };
        // Probes avoid the rings at radius 0.5, 1 and 1.5 (ticks of 0..2) and the spokes.
        // The colour bar spans the ticks around 0..7 (its top tick, 7.5 at this height).
        let top = *axis((0.0, 7.0), (720 - 120) / 36).unwrap().0.last().unwrap();
        assert!(top > 7.0 && top < 10.0);
        assert_eq!(at(112.0, 0.62), colour_map(7.0 / top));
        assert_eq!(at(112.0, 0.38), EMPTY);
        assert_eq!(at(200.0, 0.62), EMPTY);
        // Clockwise would have put the cell at 225°–270°.
        assert_eq!(at(248.0, 0.62), EMPTY);
        assert_eq!(at(0.0, 0.5), OVERLAY_RED);
    }

    #[test]
    fn polar_histogram_fails_cleanly_on_unusable_input() {
        let mut bad_edges = polar(vec![1.0; 16]);
        bad_edges.radius_edges = vec![0.0, 2.0, 1.0];
        let cases = [
            (polar(vec![0.0; 16]), "no counts"),
            (polar(vec![]), "counts has 0 cells"),
            (polar(vec![-1.0; 16]), "counts[0]"),
            (bad_edges, "strictly increasing"),
        ];
        for (chart, why) in cases {
            match chart.render_png(800, 720) {
                Err(ChartError::Render { reason, .. }) => assert!(reason.contains(why), "{reason}"),
                other => panic!("expected a render error ({why}), got {:?}", other.map(|b| b.len())),
            }
        }
        assert!(matches!(polar(vec![1.0; 16]).render_png(800, 100), Err(ChartError::Render { .. })));
    }

    #[test]
    fn write_png_replaces_file_atomically() {
        let dir = std::env::temp_dir().join(format!("chart-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("c.png");
        chart(vec![(vec![(0.0, 1.0), (1.0, 2.0)], false)]).write_png(&path).unwrap();
        assert!(path.exists() && !dir.join("c.png.tmp").exists());
        assert_eq!(decode(&std::fs::read(&path).unwrap()).0, 900);
        let err = chart(vec![]).write_png(&path).unwrap_err();
        assert!(err.to_string().contains("c.png"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
