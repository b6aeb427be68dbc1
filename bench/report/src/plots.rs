//! Plots with plotters: PNG with a bundled font (no system fontconfig),
//! SVG beside it or instead of it (`--plot-format`), so that plots scale in
//! reports and web pages.

use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;
use std::sync::Once;

/// Font family name under which the bundled font is registered.
const FONT: &str = "sans-serif";

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        plotters::style::register_font(FONT, FontStyle::Normal, epaint_default_fonts::UBUNTU_LIGHT)
            .map_err(|_| ())
            .expect("bundled font is a valid TrueType font");
        plotters::style::register_font(FONT, FontStyle::Bold, epaint_default_fonts::UBUNTU_LIGHT)
            .map_err(|_| ())
            .expect("bundled font is a valid TrueType font");
    });
}

/// Which files a plot becomes (`--plot-format`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum PlotFormat {
    /// PNG only.
    #[default]
    Png,
    /// SVG only (`.svg` where the PNG would be).
    Svg,
    /// Both, side by side.
    Both,
}

/// The format of this process's plots: set once from the command line.
static FORMAT: std::sync::atomic::AtomicU8 = std::sync::atomic::AtomicU8::new(0);

/// Sets the format of every plot this process draws from now on.
pub fn set_format(f: PlotFormat) {
    FORMAT.store(f as u8, std::sync::atomic::Ordering::Relaxed);
}

/// The format set by [`set_format`] (PNG by default).
pub fn format() -> PlotFormat {
    match FORMAT.load(std::sync::atomic::Ordering::Relaxed) {
        1 => PlotFormat::Svg,
        2 => PlotFormat::Both,
        _ => PlotFormat::Png,
    }
}

/// A plotting failure (file or drawing).
#[derive(Debug, thiserror::Error)]
#[error("cannot draw {path}: {message}")]
pub struct PlotError {
    /// The PNG being written.
    pub path: String,
    /// What went wrong.
    pub message: String,
}

/// A polyline's points.
pub type Points = Vec<(f64, f64)>;

/// One named polyline.
pub struct Series<'a> {
    /// Legend label.
    pub label: &'a str,
    /// Colour.
    pub color: RGBColor,
    /// Points (x, y).
    pub points: &'a [(f64, f64)],
    /// Dashed rather than solid.
    pub dashed: bool,
}

/// Axis description of one panel.
pub struct Panel<'a> {
    /// Caption above the panel.
    pub title: &'a str,
    /// X axis label.
    pub x_label: &'a str,
    /// Y axis label.
    pub y_label: &'a str,
    /// Logarithmic y axis.
    pub log_y: bool,
    /// Logarithmic x axis, drawn as markers (histograms with empty buckets).
    pub log_x: bool,
    /// The lines.
    pub series: Vec<Series<'a>>,
}

/// Distinguishable colours for up to seven series.
pub const PALETTE: [RGBColor; 7] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(90, 90, 90),
    RGBColor(140, 86, 75),
];

fn bounds(series: &[Series], log_y: bool) -> (f64, f64, f64, f64) {
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for s in series {
        for &(x, y) in s.points {
            if !x.is_finite() || !y.is_finite() || (log_y && y <= 0.0) {
                continue;
            }
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
    }
    if !x0.is_finite() {
        return (0.0, 1.0, if log_y { 1e-3 } else { 0.0 }, 1.0);
    }
    if x1 <= x0 {
        x1 = x0 + 1.0;
    }
    if log_y {
        (x0, x1, y0 / 1.5, y1 * 1.5)
    } else {
        let pad = ((y1 - y0) * 0.08).max(1e-9);
        (x0, x1, y0 - pad, y1 + pad)
    }
}

fn draw_panel<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, p: &Panel) -> Result<(), String> {
    let (x0, x1, y0, y1) = bounds(&p.series, p.log_y);
    let mut builder = ChartBuilder::on(area);
    builder
        .caption(p.title, (FONT, 20))
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(70);
    macro_rules! body {
        ($chart:expr) => {{
            let mut chart = $chart;
            chart
                .configure_mesh()
                .x_desc(p.x_label)
                .y_desc(p.y_label)
                .label_style((FONT, 14))
                .axis_desc_style((FONT, 15))
                .light_line_style(RGBColor(235, 235, 235))
                .draw()
                .map_err(|e| e.to_string())?;
            for s in &p.series {
                let color = s.color;
                let keep = |&(x, y): &(f64, f64)| {
                    x.is_finite() && y.is_finite() && (!p.log_y || y > 0.0) && (!p.log_x || x > 0.0)
                };
                let pts = s.points.iter().copied().filter(keep);
                if p.log_x {
                    // Histograms with empty buckets: markers, not lines across the gaps.
                    let style = ShapeStyle {
                        color: color.to_rgba(),
                        filled: !s.dashed,
                        stroke_width: 1,
                    };
                    let radius = if s.dashed { 4 } else { 2 };
                    chart
                        .draw_series(pts.map(|(x, y)| Circle::new((x, y), radius, style)))
                        .map_err(|e| e.to_string())?
                        .label(s.label)
                        .legend(move |(x, y)| Circle::new((x + 10, y), 4, color.filled()));
                    continue;
                }
                let style = ShapeStyle {
                    color: color.to_rgba(),
                    filled: false,
                    stroke_width: 2,
                };
                // Few points (a trend over runs): mark each, so that a lone one shows.
                if s.points.len() <= 30 {
                    let pts = s.points.iter().copied().filter(keep);
                    chart
                        .draw_series(pts.map(|(x, y)| Circle::new((x, y), 3, color.filled())))
                        .map_err(|e| e.to_string())?;
                }
                let anno = if s.dashed {
                    chart
                        .draw_series(DashedLineSeries::new(pts, 6, 4, style))
                        .map_err(|e| e.to_string())?
                } else {
                    chart
                        .draw_series(LineSeries::new(pts, style))
                        .map_err(|e| e.to_string())?
                };
                anno.label(s.label).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                });
            }
            chart
                .configure_series_labels()
                .label_font((FONT, 14))
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .position(SeriesLabelPosition::UpperRight)
                .draw()
                .map_err(|e| e.to_string())?;
        }};
    }
    if p.log_x && !p.log_y {
        let (lx0, lx1) = (x0.max(0.1) / 1.3, x1 * 1.3);
        body!(builder
            .build_cartesian_2d((lx0..lx1).log_scale(), y0..y1)
            .map_err(|e| e.to_string())?);
    } else if p.log_x {
        let (lx0, lx1) = (x0.max(0.1) / 1.3, x1 * 1.3);
        body!(builder
            .build_cartesian_2d((lx0..lx1).log_scale(), (y0..y1).log_scale())
            .map_err(|e| e.to_string())?);
    } else if p.log_y {
        body!(builder
            .build_cartesian_2d(x0..x1, (y0..y1).log_scale())
            .map_err(|e| e.to_string())?);
    } else {
        body!(builder
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(|e| e.to_string())?);
    }
    Ok(())
}

/// Draws `panels` in a grid of `rows × cols` at the given size, into the
/// PNG `path` and/or the SVG beside it, as [`format`] says.
pub fn draw_grid(
    path: &Path,
    size: (u32, u32),
    rows: usize,
    cols: usize,
    panels: &[Panel],
) -> Result<(), PlotError> {
    register_font();
    let err = |path: &Path, message: String| PlotError {
        path: path.display().to_string(),
        message,
    };
    fn draw<DB: DrawingBackend>(
        root: DrawingArea<DB, Shift>,
        rows: usize,
        cols: usize,
        panels: &[Panel],
    ) -> std::io::Result<()> {
        root.fill(&WHITE)
            .map_err(|e| std::io::Error::other(e.to_string()))?;
        let areas = root.split_evenly((rows, cols));
        for (area, panel) in areas.iter().zip(panels) {
            draw_panel(area, panel).map_err(std::io::Error::other)?;
        }
        root.present()
            .map_err(|e| std::io::Error::other(e.to_string()))
    }
    let f = format();
    // Drawn into a temporary beside the target and renamed over it, so a full
    // disk never leaves a truncated file.
    if f != PlotFormat::Svg {
        loop_platform::fsutil::replace_atomic(path, "tmp.png", |tmp| {
            draw(
                BitMapBackend::new(tmp, size).into_drawing_area(),
                rows,
                cols,
                panels,
            )
        })
        .map_err(|e| err(path, e.to_string()))?;
    }
    if f != PlotFormat::Png {
        let svg = path.with_extension("svg");
        loop_platform::fsutil::replace_atomic(&svg, "tmp.svg", |tmp| {
            draw(
                SVGBackend::new(tmp, size).into_drawing_area(),
                rows,
                cols,
                panels,
            )
        })
        .map_err(|e| err(&svg, e.to_string()))?;
    }
    Ok(())
}

/// The trial-to-trial gain per frequency of both learning laws, with the
/// line at 1 above which an error component grows from trial to trial; the
/// lower panel shows what that gain does to a component over 1000 trials.
pub fn write_gain_plot(
    path: &Path,
    f: &ilc::frequency::FrequencyCondition,
) -> Result<(), PlotError> {
    let pts = |power: i32, g: fn(&ilc::frequency::GainPoint) -> f64| -> Points {
        f.points
            .iter()
            .map(|p| (p.hz, g(p).powi(power).clamp(1e-12, 1e12)))
            .collect()
    };
    let all = [pts(1, |p| p.paper), pts(1, |p| p.robust)];
    let near = [pts(1000, |p| p.paper), pts(1000, |p| p.robust)];
    let one: Points = f.points.iter().map(|p| (p.hz, 1.0)).collect();
    let robust_label = format!("robust ({})", f.q_filter);
    fn lines(data: &[Points; 2]) -> Vec<Series<'_>> {
        vec![
            Series {
                label: "paper",
                color: PALETTE[1],
                points: &data[0],
                dashed: false,
            },
            Series {
                label: "robust",
                color: PALETTE[0],
                points: &data[1],
                dashed: false,
            },
        ]
    }
    let mut top = lines(&all);
    let mut bottom = lines(&near);
    for s in [&mut top, &mut bottom] {
        s[1].label = &robust_label;
        s.push(Series {
            label: "1 (no growth)",
            color: PALETTE[5],
            points: &one,
            dashed: true,
        });
    }
    let panels = [
        Panel {
            title: "trial-to-trial gain, worst over the trajectory",
            x_label: "frequency (Hz)",
            y_label: "gain per trial",
            log_y: false,
            log_x: true,
            series: top,
        },
        Panel {
            title: "the same over 1000 trials (gain^1000): above 1 grows",
            x_label: "frequency (Hz)",
            y_label: "gain over 1000 trials",
            log_y: true,
            log_x: true,
            series: bottom,
        },
    ];
    draw_grid(path, (1000, 1100), 2, 1, &panels)
}

/// Writes the experiment's figures into `dir` and returns the files written:
/// max |e| per trial (log scale), and the paper's figures for the first and
/// the last trial (positions, velocities, position errors).
pub fn write_experiment_figures<const N: usize>(
    dir: &Path,
    cfg: &loop_core::Config,
    metrics: &[ilc::TrialMetrics<N>],
    first: &ilc::TrialTrace<N>,
    last: &ilc::TrialTrace<N>,
) -> Result<Vec<std::path::PathBuf>, PlotError> {
    let mut written = Vec::new();
    let traj = loop_core::Trajectory::<N>::new(&cfg.trajectory);
    let period = cfg.period_s();

    // 1. Learning curve.
    let curves: Vec<Vec<(f64, f64)>> = (0..N)
        .map(|j| {
            metrics
                .iter()
                .map(|m| (m.trial as f64, m.max_abs_e[j]))
                .collect()
        })
        .collect();
    let labels: Vec<String> = (1..=N).map(|j| format!("joint {j}")).collect();
    let path = dir.join("max_error_per_trial.png");
    draw_grid(
        &path,
        (1000, 650),
        1,
        1,
        &[Panel {
            title: "max |e| per trial (DO-ILC learning)",
            x_label: "trial k",
            y_label: "max |e| (rad)",
            log_y: true,
            log_x: false,
            series: (0..N)
                .map(|j| Series {
                    label: &labels[j],
                    color: PALETTE[j % PALETTE.len()],
                    points: &curves[j],
                    dashed: false,
                })
                .collect(),
        }],
    )?;
    written.push(path);

    // 2. Paper's figures: desired vs actual, first and last trial.
    let time = |n: usize| n as f64 * period;
    let desired = |trace: &ilc::TrialTrace<N>, vel: bool, j: usize| -> Vec<(f64, f64)> {
        (0..trace.q.len())
            .map(|n| {
                let d = traj.at_tick(n, period);
                (time(n), if vel { d.qd[j] } else { d.q[j] })
            })
            .collect()
    };
    let actual = |trace: &ilc::TrialTrace<N>, vel: bool, j: usize| -> Vec<(f64, f64)> {
        let src = if vel { &trace.qd } else { &trace.q };
        src.iter()
            .enumerate()
            .map(|(n, v)| (time(n), v[j]))
            .collect()
    };
    for (vel, name, unit) in [(false, "position", "rad"), (true, "velocity", "rad/s")] {
        let mut data = Vec::new();
        let mut titles = Vec::new();
        for j in 0..N {
            for trace in [first, last] {
                data.push((desired(trace, vel, j), actual(trace, vel, j)));
                titles.push(format!("joint {} {name}, trial {}", j + 1, trace.trial));
            }
        }
        let ylabel = format!("{name} ({unit})");
        let panels: Vec<Panel> = data
            .iter()
            .zip(&titles)
            .map(|((d, a), t)| Panel {
                title: t,
                x_label: "t (s)",
                y_label: &ylabel,
                log_y: false,
                log_x: false,
                series: vec![
                    Series {
                        label: "desired",
                        color: PALETTE[5],
                        points: d,
                        dashed: true,
                    },
                    Series {
                        label: "actual",
                        color: PALETTE[0],
                        points: a,
                        dashed: false,
                    },
                ],
            })
            .collect();
        let path = dir.join(format!("{name}.png"));
        draw_grid(&path, (1400, 400 * N as u32), N, 2, &panels)?;
        written.push(path);
    }

    // 3. Position error, first against last trial.
    let err = |trace: &ilc::TrialTrace<N>, j: usize| -> Vec<(f64, f64)> {
        ilc::lockstep::trace_errors(cfg, trace)
            .iter()
            .enumerate()
            .map(|(n, (e, _))| (time(n), e[j]))
            .collect()
    };
    let errs: Vec<(Points, Points)> = (0..N).map(|j| (err(first, j), err(last, j))).collect();
    let titles: Vec<String> = (0..N)
        .map(|j| format!("joint {} position error", j + 1))
        .collect();
    let l1 = format!("trial {}", first.trial);
    let l2 = format!("trial {}", last.trial);
    let panels: Vec<Panel> = errs
        .iter()
        .zip(&titles)
        .map(|((a, b), t)| Panel {
            title: t,
            x_label: "t (s)",
            y_label: "e (rad)",
            log_y: false,
            log_x: false,
            series: vec![
                Series {
                    label: &l1,
                    color: PALETTE[1],
                    points: a,
                    dashed: false,
                },
                Series {
                    label: &l2,
                    color: PALETTE[0],
                    points: b,
                    dashed: false,
                },
            ],
        })
        .collect();
    let path = dir.join("position_error.png");
    draw_grid(&path, (1000, 400 * N as u32), N, 1, &panels)?;
    written.push(path);
    Ok(written)
}

/// OSADL-style latency plot: samples per 1 us bucket on a log scale, one
/// line per histogram, the floor (if given) drawn dashed in grey.
pub fn write_latency_histograms(
    path: &Path,
    hists: &[loop_stats::StoredHistogram],
    floor: Option<&loop_stats::StoredHistogram>,
) -> Result<(), PlotError> {
    let decode = |h: &loop_stats::StoredHistogram| -> Result<Points, PlotError> {
        let d = h.decode().map_err(|e| PlotError {
            path: path.display().to_string(),
            message: e,
        })?;
        let inner = d.inner();
        if inner.is_empty() {
            return Ok(Vec::new());
        }
        // 1 us buckets up to the max (coarser past 2 ms to bound the point count).
        let step = if inner.max() > 2_000_000 {
            10_000
        } else {
            1_000
        };
        Ok(inner
            .iter_linear(step)
            .filter(|v| v.count_since_last_iteration() > 0)
            .map(|v| {
                (
                    v.value_iterated_to() as f64 / 1000.0,
                    v.count_since_last_iteration() as f64,
                )
            })
            .collect())
    };
    let mut data: Vec<(String, Points, bool)> = Vec::new();
    if let Some(f) = floor {
        data.push((format!("{} (floor)", f.name), decode(f)?, true));
    }
    for h in hists {
        data.push((h.name.clone(), decode(h)?, false));
    }
    let series: Vec<Series> = data
        .iter()
        .enumerate()
        .map(|(i, (label, pts, dashed))| Series {
            label,
            color: if *dashed { PALETTE[5] } else { PALETTE[i % 5] },
            points: pts,
            dashed: *dashed,
        })
        .collect();
    draw_grid(
        path,
        (1200, 700),
        1,
        1,
        &[Panel {
            title: "latency histograms (samples per bucket)",
            x_label: "latency (us, log scale)",
            y_label: "samples",
            log_y: true,
            log_x: true,
            series,
        }],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_formats_draw_the_same_panel_and_the_svg_is_well_formed() {
        let dir = std::env::temp_dir().join(format!("plots-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("p.png");
        let pts: Points = (1..50).map(|i| (i as f64, (i * i) as f64)).collect();
        let panel = Panel {
            title: "squares",
            x_label: "n",
            y_label: "n^2",
            log_y: true,
            log_x: false,
            series: vec![Series {
                label: "n^2",
                color: PALETTE[0],
                points: &pts,
                dashed: false,
            }],
        };
        set_format(PlotFormat::Both);
        let drawn = draw_grid(&path, (400, 300), 1, 1, &[panel]);
        set_format(PlotFormat::Png);
        drawn.unwrap();
        assert_eq!(&std::fs::read(&path).unwrap()[1..4], b"PNG");
        let svg = std::fs::read_to_string(dir.join("p.svg")).unwrap();
        let doc = roxmltree::Document::parse(&svg).unwrap();
        assert_eq!(doc.root_element().tag_name().name(), "svg");
        assert_eq!(doc.root_element().attribute("width"), Some("400"));
        let texts: Vec<&str> = doc
            .descendants()
            .filter(|n| n.has_tag_name("text"))
            .filter_map(|n| n.text())
            .map(str::trim)
            .collect();
        assert!(texts.contains(&"squares"), "{texts:?}");
        assert!(doc.descendants().any(|n| n.has_tag_name("polyline")));
    }
}
