//! What `bench scale` writes for people: `scale.md` (the tables and the
//! verdicts) and one plot per sweep.

use bench_report::plots::{draw_grid, Panel, Points, Series, PALETTE};
use bench_report::scale::{ScaleCell, ScaleReport, Sweep};
use loop_stats::us;
use std::path::{Path, PathBuf};

/// Both sweeps' tables, the verdicts and the offline check, as Markdown.
pub fn markdown(r: &ScaleReport) -> String {
    let mut s = String::from("# bench scale\n\n");
    if let Some(p) = &r.provenance {
        s.push_str(&format!("Machine: {}. ", p.cpu_model));
    }
    s.push_str(&format!(
        "Build {}. {} cells in {:.0} s. Each loop ran {} trials of {} ticks per cell.\n\n",
        r.build,
        r.cells.len(),
        r.wall_s,
        r.cells.first().map_or(0, |c| c.trials),
        r.config.ticks_per_trial()
    ));
    for (sweep, title) in [
        (Sweep::Rate, "Rate sweep (one loop)"),
        (Sweep::Loops, "Loop sweep"),
    ] {
        let cells: Vec<&ScaleCell> = r.cells.iter().filter(|c| c.sweep == sweep).collect();
        if cells.is_empty() {
            continue;
        }
        s.push_str(&format!("## {title}\n\n"));
        s.push_str(&cells_table(&cells));
        s.push('\n');
        for v in r.verdicts.iter().filter(|v| v.sweep == sweep) {
            s.push_str(&format!("- {}\n", v.text));
        }
        s.push('\n');
    }
    s.push_str(MEANING);
    if !r.offline.is_empty() {
        s.push_str(&offline_table(r));
    }
    s
}

const MEANING: &str = "CPU: user + system time per tick of the real-time thread \
(getrusage: the sum is the thread's exact run time, the split between user \
and system follows the kernel's tick samples). Floor: an empty absolute-sleep \
loop at the cell's rate, core and priority, run just before the loop; its \
wakes later than the deadline D are stalls the platform shows with no loop \
at all. s2t: state-to-torque latency. Misses by cause: plant woke late / \
controller woke late / controller computed late / delivery late / unanswered / \
rejected. Only the first is the plant's own (a VM stall of its vCPU); the \
verdicts count the other five. sc/t, cs/t: system calls and context switches \
per tick, plant / controller.\n\n";

fn cells_table(cells: &[&ScaleCell]) -> String {
    let mut s = String::from(
        "| wait | placement | rate | loops | CPU/tick plant (user+sys) | CPU/tick controller | floor CPU/tick | s2t p50 / p99 / p99.9 | wake p99 (floor) | slack p0.1 | misses by cause | beyond the plant /10k ticks | floor wakes > D | sc/t | cs/t | replay |\n\
         |---|---|---:|---:|---|---|---|---|---|---:|---|---:|---:|---|---|---|\n",
    );
    let cpu = |c: &bench_report::scale::CpuPerTick| {
        format!(
            "{:.1} ({:.1}+{:.1}) us",
            c.total_ns() / 1e3,
            c.user_ns / 1e3,
            c.system_ns / 1e3
        )
    };
    let calls = |x: Option<f64>| x.map_or("-".into(), |v| format!("{v:.2}"));
    for c in cells {
        let f = &c.figures;
        let m = &f.misses;
        s.push_str(&format!(
            "| {} | {} | {} Hz | {} | {} | {} | {} | {} / {} / {} us | {} ({}) us | {} us | {}/{}/{}/{}/{}/{} | {:.1} | {} | {} / {} | {:.2} / {:.2} | {} |\n",
            c.wait.name(),
            c.placement.name(),
            c.rate_hz,
            c.loops,
            cpu(&f.plant_cpu),
            cpu(&f.controller_cpu),
            c.floor.map_or("-".into(), |fl| format!("{:.1} us", fl.cpu.total_ns() / 1e3)),
            us(f.s2t_p50_ns),
            us(f.s2t_p99_ns),
            us(f.s2t_p999_ns),
            us(f.plant_wake_p99_ns),
            c.floor.map_or("-".into(), |fl| us(fl.wake_p99_ns)),
            us(f.slack_p001_ns),
            m.plant_woke_late,
            m.controller_woke_late,
            m.controller_computed_late,
            m.delivery_late,
            m.unanswered,
            m.rejected_torque,
            f.loop_caused_misses as f64 * 1e4 / f.ticks.max(1) as f64,
            c.floor.map_or("-".into(), |fl| fl.wakes_past_deadline.to_string()),
            calls(f.plant_syscalls_per_tick),
            calls(f.controller_syscalls_per_tick),
            f.plant_switches_per_tick,
            f.controller_switches_per_tick,
            if f.replay_identical { "identical" } else { "DIFFERS" },
        ));
    }
    s
}

fn offline_table(r: &ScaleReport) -> String {
    let mut s = format!(
        "## Learning offline (paper law, {} trials)\n\n\
         | rate | max abs e, trial 1 (rad) | max abs e, last trial (rad) | last / {} Hz | converged | cond. 1 | cond. 2 | paper gain peak | at Nyquist |\n\
         |---:|---|---|---|---|---|---|---|---:|\n",
        r.offline.first().map_or(0, |o| o.trials),
        r.offline.first().map_or(0, |o| o.rate_hz),
    );
    let v3 = |v: &[f64; 3], p: usize| format!("{:.p$e}, {:.p$e}, {:.p$e}", v[0], v[1], v[2]);
    let holds = |b: bool| if b { "holds" } else { "fails" };
    for o in &r.offline {
        s.push_str(&format!(
            "| {} Hz | {} | {} | {:.2}, {:.2}, {:.2} | {} | {} | {} | {:.6} at {:.0} Hz | {:.6} |\n",
            o.rate_hz,
            v3(&o.first_max_abs_e, 2),
            v3(&o.last_max_abs_e, 3),
            o.last_over_reference[0],
            o.last_over_reference[1],
            o.last_over_reference[2],
            if o.converged { "yes" } else { "NO" },
            holds(o.condition1_holds),
            holds(o.condition2_holds),
            o.paper_peak_gain,
            o.paper_peak_hz,
            o.paper_at_nyquist,
        ));
    }
    s.push_str(
        "\nConverged: every joint's last max |e| is below a fifth of trial 1's. \
         The conditions are sufficient, not necessary (docs/learning.md); the \
         paper law's gain at Nyquist moves with the period.\n",
    );
    s
}

/// The rows of one sweep: (label, cells sorted along the axis).
fn rows(r: &ScaleReport, sweep: Sweep) -> Vec<(String, Vec<&ScaleCell>)> {
    let mut out: Vec<(String, Vec<&ScaleCell>)> = Vec::new();
    for c in r.cells.iter().filter(|c| c.sweep == sweep) {
        let label = format!("{}, {}", c.wait.name(), c.placement.name());
        match out.iter_mut().find(|(l, _)| *l == label) {
            Some((_, v)) => v.push(c),
            None => out.push((label, vec![c])),
        }
    }
    for (_, v) in &mut out {
        v.sort_by_key(|c| c.axis_value());
    }
    out
}

/// Draws `scale_rate.png` and `scale_loops.png` (or SVG, as set): CPU per
/// tick and s2t p99 against the sweep's axis, one line per row. Returns the
/// files written.
pub fn write_plots(
    dir: &Path,
    r: &ScaleReport,
) -> Result<Vec<PathBuf>, bench_report::plots::PlotError> {
    let mut files = Vec::new();
    for (sweep, file, x_label) in [
        (Sweep::Rate, "scale_rate.png", "loop rate (Hz)"),
        (Sweep::Loops, "scale_loops.png", "loops side by side"),
    ] {
        let rows = rows(r, sweep);
        if rows.is_empty() {
            continue;
        }
        let line = |cells: &[&ScaleCell], y: fn(&ScaleCell) -> f64| -> Points {
            cells
                .iter()
                .map(|c| (c.axis_value() as f64, y(c)))
                .collect()
        };
        let mut data: Vec<(String, Points, Points, Points)> = Vec::new();
        for (label, cells) in &rows {
            data.push((
                label.clone(),
                line(cells, |c| c.figures.plant_cpu.total_ns() / 1e3),
                line(cells, |c| c.figures.controller_cpu.total_ns() / 1e3),
                line(cells, |c| c.figures.s2t_p99_ns as f64 / 1e3),
            ));
        }
        let labels: Vec<(String, String)> = data
            .iter()
            .map(|(l, ..)| (format!("plant, {l}"), format!("controller, {l}")))
            .collect();
        // The budget of a tick, beside what it costs: the period and the deadline.
        let period = line(&rows[0].1, |c| c.period_us as f64);
        let deadline = line(&rows[0].1, |c| c.deadline_us as f64);
        let floor: Points = rows[0]
            .1
            .iter()
            .filter_map(|c| Some((c.axis_value() as f64, c.floor?.cpu.total_ns() / 1e3)))
            .collect();
        let grey = PALETTE[5];
        let mut cpu = vec![Series {
            label: "period",
            color: grey,
            points: &period,
            dashed: true,
        }];
        if !floor.is_empty() {
            cpu.push(Series {
                label: "floor: an empty timed loop",
                color: PALETTE[6],
                points: &floor,
                dashed: true,
            });
        }
        let mut s2t = vec![Series {
            label: "deadline",
            color: grey,
            points: &deadline,
            dashed: true,
        }];
        for (i, ((label, plant, ctrl, p99), (pl, cl))) in data.iter().zip(&labels).enumerate() {
            let color = PALETTE[i % 5];
            cpu.push(Series {
                label: pl,
                color,
                points: plant,
                dashed: false,
            });
            cpu.push(Series {
                label: cl,
                color,
                points: ctrl,
                dashed: true,
            });
            s2t.push(Series {
                label,
                color,
                points: p99,
                dashed: false,
            });
        }
        let panels = [
            Panel {
                title: "CPU time per tick, plant solid, controller dashed (flat = O(1) per tick)",
                x_label,
                y_label: "user + system per tick (us)",
                log_y: true,
                log_x: false,
                series: cpu,
            },
            Panel {
                title: "state-to-torque latency p99",
                x_label,
                y_label: "p99 (us)",
                log_y: true,
                log_x: false,
                series: s2t,
            },
        ];
        let path = dir.join(file);
        draw_grid(&path, (1000, 1100), 2, 1, &panels)?;
        files.push(path);
    }
    Ok(files)
}
