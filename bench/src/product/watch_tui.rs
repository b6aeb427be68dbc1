//! The presentation of `bench watch`: the live terminal view (ratatui) and
//! the one-shot text. Refreshes about every second (each new snapshot),
//! quits on `q`, Esc or Ctrl-C.

use bench_report::watch::{WatchView, CAUSES};
use loop_transport::TelemetryWatcher;
use ratatui::crossterm::event::{self, Event, KeyCode, KeyEventKind, KeyModifiers};
use ratatui::layout::{Constraint, Layout};
use ratatui::style::{Color, Style, Stylize};
use ratatui::text::Line;
use ratatui::widgets::{Block, Borders, Paragraph, Row, Sparkline, Table};
use ratatui::Frame;
use std::io::IsTerminal;
use std::time::{Duration, Instant};

/// The one-shot text of `bench watch --once`.
pub fn text(v: &WatchView, prefix: &str) -> String {
    let mut s = format!(
        "loop `{prefix}`, snapshot {}: trial {} tick {}, max |e| so far {:.3e} rad\n",
        v.snapshot, v.trial, v.index, v.trial_max_abs_e
    );
    for (name, l) in [
        ("plant wake", &v.wake),
        ("state-to-torque", &v.state_to_torque),
    ] {
        s.push_str(&format!(
            "{name:<16} p50 {:>8.1} us  p99 {:>8.1} us  max {:>8.1} us (last second)\n",
            l.p50_us, l.p99_us, l.max_us
        ));
    }
    let causes: Vec<String> = v
        .misses_by_cause
        .iter()
        .filter(|(_, n)| **n > 0)
        .map(|(c, n)| format!("{c} {n}"))
        .collect();
    s.push_str(&format!(
        "misses {}{}\n",
        v.misses,
        if causes.is_empty() {
            String::new()
        } else {
            format!(" ({})", causes.join(", "))
        }
    ));
    s
}

/// Draws the view. `silent` is how long no snapshot arrived.
pub fn render(f: &mut Frame, v: &WatchView, prefix: &str, silent: Duration) {
    let [head, lat, misses, spark, foot] = Layout::vertical([
        Constraint::Length(3),
        Constraint::Length(5),
        Constraint::Length(8),
        Constraint::Min(5),
        Constraint::Length(1),
    ])
    .areas(f.area());
    let stale = if silent > Duration::from_secs(3) {
        format!(
            "  NO TELEMETRY FOR {:.0} s (loop stopped?)",
            silent.as_secs_f64()
        )
    } else {
        String::new()
    };
    let title = format!(
        "trial {}  tick {}  max |e| so far {:.3e} rad  ({} ticks, {} answered in the last second){stale}",
        v.trial, v.index, v.trial_max_abs_e, v.ticks, v.answered
    );
    f.render_widget(
        Paragraph::new(title).block(Block::default().borders(Borders::ALL).title(format!(
            " bench watch: loop `{prefix}`, snapshot {} ",
            v.snapshot
        ))),
        head,
    );
    let row = |name: &str, l: &bench_report::watch::Latency| {
        Row::new(vec![
            name.to_string(),
            format!("{:.1}", l.p50_us),
            format!("{:.1}", l.p99_us),
            format!("{:.1}", l.max_us),
        ])
    };
    let table = Table::new(
        vec![
            row("plant wake", &v.wake),
            row("state-to-torque", &v.state_to_torque),
        ],
        [
            Constraint::Length(18),
            Constraint::Length(10),
            Constraint::Length(10),
            Constraint::Length(10),
        ],
    )
    .header(Row::new(vec!["latency (us)", "p50", "p99", "max"]).bold())
    .block(
        Block::default()
            .borders(Borders::ALL)
            .title(" last second "),
    );
    f.render_widget(table, lat);
    let mut lines: Vec<Line> = CAUSES
        .iter()
        .map(|c| {
            let n = v.misses_by_cause.get(c).copied().unwrap_or(0);
            let line = Line::from(format!("{c:<26}{n:>10}"));
            if n > 0 {
                line.style(Style::default().fg(Color::Yellow))
            } else {
                line
            }
        })
        .collect();
    if v.records_dropped > 0 {
        lines.push(Line::from(format!(
            "telemetry records dropped {:>10}",
            v.records_dropped
        )));
    }
    f.render_widget(
        Paragraph::new(lines).block(
            Block::default()
                .borders(Borders::ALL)
                .title(format!(" misses since start: {} ", v.misses)),
        ),
        misses,
    );
    // Max |e| per trial, in micro-radians, newest at the right.
    let width = spark.width.saturating_sub(2) as usize;
    let data: Vec<u64> = v
        .trials
        .values()
        .rev()
        .take(width)
        .rev()
        .map(|e| (e * 1e6) as u64)
        .collect();
    let (first, last) = (v.trials.keys().next(), v.trials.values().last());
    f.render_widget(
        Sparkline::default()
            .data(&data)
            .block(Block::default().borders(Borders::ALL).title(format!(
                " max |e| per trial ({} trials from {}; last {}) ",
                v.trials.len(),
                first.map_or("-".into(), |t| t.to_string()),
                last.map_or("-".into(), |e| format!("{e:.3e} rad"))
            ))),
        spark,
    );
    f.render_widget(Paragraph::new("q: quit"), foot);
}

/// The live view until `q`, Esc or Ctrl-C.
pub fn live(watcher: &TelemetryWatcher, prefix: &str) -> anyhow::Result<u8> {
    if !std::io::stdout().is_terminal() {
        anyhow::bail!("bench watch draws on a terminal; for scripts use --once --json");
    }
    let mut view: Option<WatchView> = None;
    let mut last = Instant::now();
    let mut terminal = ratatui::init();
    let result = (|| -> anyhow::Result<()> {
        loop {
            if let Some(s) = watcher.newest()? {
                match view.as_mut() {
                    Some(v) => v.update(&s),
                    None => view = Some(WatchView::new(&s)),
                }
                last = Instant::now();
            }
            terminal.draw(|f| match &view {
                Some(v) => render(f, v, prefix, last.elapsed()),
                None => f.render_widget(
                    Paragraph::new(format!(
                        "waiting for telemetry on prefix `{prefix}` ({:.0} s)... q: quit",
                        last.elapsed().as_secs_f64()
                    )),
                    f.area(),
                ),
            })?;
            if event::poll(Duration::from_millis(250))? {
                if let Event::Key(k) = event::read()? {
                    let ctrl_c =
                        k.code == KeyCode::Char('c') && k.modifiers.contains(KeyModifiers::CONTROL);
                    let quit = matches!(k.code, KeyCode::Char('q') | KeyCode::Esc) || ctrl_c;
                    if k.kind == KeyEventKind::Press && quit {
                        return Ok(());
                    }
                }
            }
            if loop_platform::signals::stop_requested() {
                return Ok(());
            }
        }
    })();
    ratatui::restore();
    result.map(|_| 0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use loop_core::wire::TelemetrySnapshot;
    use ratatui::backend::TestBackend;

    #[test]
    fn the_view_shows_latencies_misses_and_the_trials() {
        let mut s = TelemetrySnapshot {
            number: 9,
            ticks: 1000,
            answered: 999,
            wake_ns: [21_500, 48_000, 95_000],
            state_to_torque_ns: [30_000, 61_000, 130_000],
            misses_by_cause: [0, 0, 0, 0, 1, 0],
            trial: 4,
            index: 120,
            trial_max_abs_e: 0.0123,
            recent_first_trial: 1,
            recent_count: 3,
            ..Default::default()
        };
        s.recent_max_abs_e[..3].copy_from_slice(&[0.3, 0.1, 0.05]);
        let v = WatchView::new(&s);
        let mut t = ratatui::Terminal::new(TestBackend::new(110, 26)).unwrap();
        t.draw(|f| render(f, &v, "puma-ilc", Duration::ZERO))
            .unwrap();
        let screen: String = t
            .backend()
            .buffer()
            .content()
            .iter()
            .map(|c| c.symbol())
            .collect();
        for want in [
            "snapshot 9",
            "trial 4",
            "21.5",
            "130.0",
            "unanswered",
            "misses since start: 1",
            "3 trials from 1",
        ] {
            assert!(screen.contains(want), "{want:?} missing from the screen");
        }
        let text = text(&v, "puma-ilc");
        assert!(text.contains("misses 1 (unanswered 1)"), "{text}");
    }
}
