//! The terminal view of `flowssc top`: one table row per stage, redrawn on every refresh.

use std::time::Duration;

use ratatui::crossterm::event::{self, Event, KeyCode, KeyEventKind, KeyModifiers};
use ratatui::layout::{Constraint, Layout};
use ratatui::style::{Modifier, Style};
use ratatui::text::Line;
use ratatui::widgets::{Block, Paragraph, Row, Table};
use ratatui::{DefaultTerminal, Frame};

use super::Snapshot;
use super::tally::{Percentiles, StageView};

/// The terminal in the monitor's hands (alternate screen, raw mode) until dropped.
pub struct Screen {
    terminal: DefaultTerminal,
}

impl Screen {
    /// Takes over the terminal.
    pub fn open() -> anyhow::Result<Self> {
        Ok(Self {
            terminal: ratatui::try_init().map_err(|e| {
                anyhow::anyhow!(
                    "cannot open the terminal view ({e}); --json prints snapshots instead"
                )
            })?,
        })
    }

    /// Redraws the view of `snapshot`.
    pub fn draw(
        &mut self,
        snapshot: &Snapshot,
        interval: Duration,
        window: Duration,
    ) -> anyhow::Result<()> {
        self.terminal
            .draw(|frame| render(frame, snapshot, interval, window))?;
        Ok(())
    }
}

impl Drop for Screen {
    fn drop(&mut self) {
        ratatui::restore();
    }
}

/// Waits up to `timeout` for a key; `true` for `q`, Esc or Ctrl-C.
pub fn quit_requested(timeout: Duration) -> anyhow::Result<bool> {
    if !event::poll(timeout)? {
        return Ok(false);
    }
    Ok(match event::read()? {
        Event::Key(key) if key.kind == KeyEventKind::Press => {
            matches!(key.code, KeyCode::Char('q') | KeyCode::Esc)
                || (key.code == KeyCode::Char('c') && key.modifiers.contains(KeyModifiers::CONTROL))
        }
        _ => false,
    })
}

/// `p50 / p99` in milliseconds, `-` without samples.
fn pair(p: &Percentiles) -> String {
    match (p.p50, p.p99) {
        (Some(a), Some(b)) => format!("{a:.0} / {b:.0}"),
        _ => "-".into(),
    }
}

/// The drops of a row as `reason n, ...`, `-` for none.
fn drops(row: &StageView) -> String {
    if row.dropped.is_empty() {
        return "-".into();
    }
    row.dropped
        .iter()
        .map(|(reason, n)| format!("{reason} {n}"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// The table cells of one row.
pub fn cells(row: &StageView) -> Vec<String> {
    let opt = |v: Option<f64>, digits: usize| v.map_or("-".into(), |v| format!("{v:.digits$}"));
    vec![
        row.stage.clone(),
        row.pid.map_or("-".into(), |p| {
            if row.alive {
                p.to_string()
            } else {
                format!("{p} (dead)")
            }
        }),
        row.state.clone(),
        row.restarts.to_string(),
        format!("{:.1}", row.rate_hz),
        pair(&row.frame_ms),
        pair(&row.age_ms),
        format!("{:.0}%", row.degraded_share * 100.0),
        drops(row),
        format!("{:.0}%", row.cpu_percent),
        opt(row.rss_mib.or(Some(row.peak_rss_mib)), 0),
        opt(row.since_beat_ms, 0),
    ]
}

const HEADER: [&str; 12] = [
    "stage",
    "pid",
    "state",
    "restarts",
    "frames/s",
    "frame ms p50/p99",
    "age ms p50/p99",
    "DEGRADED",
    "drops",
    "CPU",
    "RSS MiB",
    "beat ms",
];

fn render(frame: &mut Frame, s: &Snapshot, interval: Duration, window: Duration) {
    let [top, table, bottom] = Layout::vertical([
        Constraint::Length(2),
        Constraint::Min(4),
        Constraint::Length(1),
    ])
    .areas(frame.area());
    let summary = format!(
        "prefix {}  supervisor {} ({})  nodes {} alive, {} dead  shm {:.1} MiB in {} files  heartbeats {}",
        s.prefix,
        s.supervisor_pid.map_or("-".into(), |p| p.to_string()),
        s.supervisor_rss_mib
            .map_or("-".into(), |m| format!("{m:.0} MiB")),
        s.nodes_alive,
        s.nodes_dead,
        s.shm.bytes as f64 / (1024.0 * 1024.0),
        s.shm.files,
        s.heartbeats,
    );
    frame.render_widget(
        Paragraph::new(vec![
            Line::from(summary),
            Line::from(format!(
                "window {:.0} of {} s, refresh {} ms",
                s.window_s,
                window.as_secs(),
                interval.as_millis()
            )),
        ]),
        top,
    );
    let rows = s.stages.iter().map(|r| Row::new(cells(r)));
    let widths = [
        Constraint::Length(8),
        Constraint::Length(14),
        Constraint::Length(9),
        Constraint::Length(8),
        Constraint::Length(9),
        Constraint::Length(17),
        Constraint::Length(15),
        Constraint::Length(9),
        Constraint::Min(12),
        Constraint::Length(5),
        Constraint::Length(8),
        Constraint::Length(8),
    ];
    frame.render_widget(
        Table::new(rows, widths)
            .header(Row::new(HEADER).style(Style::new().add_modifier(Modifier::BOLD)))
            .block(Block::bordered().title(" flowssc top ")),
        table,
    );
    frame.render_widget(Paragraph::new("q: quit"), bottom);
}

#[cfg(test)]
mod tests {
    use ratatui::Terminal;
    use ratatui::backend::TestBackend;

    use super::*;
    use crate::commands::top::ShmUse;

    fn row(stage: &str) -> StageView {
        StageView {
            stage: stage.into(),
            pid: Some(42),
            alive: true,
            state: "ready".into(),
            restarts: 2,
            frames_out: 100,
            rate_hz: 9.96,
            frame_ms: Percentiles {
                p50: Some(81.0),
                p99: Some(95.0),
                n: 50,
            },
            age_ms: Percentiles::default(),
            dropped: [("late".to_owned(), 3)].into(),
            dropped_rate_hz: 0.1,
            degraded_share: 0.25,
            cpu_percent: 97.0,
            peak_rss_mib: 300.0,
            rss_mib: Some(250.0),
            since_beat_ms: Some(12.0),
            busy_ms: None,
        }
    }

    #[test]
    fn a_row_shows_rate_percentiles_drops_and_resources() {
        let cells = cells(&row("refine"));
        assert_eq!(
            cells,
            [
                "refine", "42", "ready", "2", "10.0", "81 / 95", "-", "25%", "late 3", "97%",
                "250", "12"
            ]
        );
        let dead = StageView {
            alive: false,
            ..row("coarse")
        };
        assert_eq!(super::cells(&dead)[1], "42 (dead)");
    }

    #[test]
    fn the_view_draws_every_stage() {
        let snapshot = Snapshot {
            prefix: "p_".into(),
            attached_s: 3.0,
            window_s: 3.0,
            nodes_alive: 5,
            nodes_dead: 0,
            supervisor_pid: Some(7),
            supervisor_rss_mib: Some(20.0),
            shm: ShmUse {
                files: 12,
                bytes: 3 << 20,
            },
            heartbeats: 77,
            stages: ["ingest", "coarse", "refine", "decode"].map(row).to_vec(),
        };
        let mut terminal = Terminal::new(TestBackend::new(180, 12)).unwrap();
        terminal
            .draw(|f| {
                render(
                    f,
                    &snapshot,
                    Duration::from_secs(1),
                    Duration::from_secs(10),
                )
            })
            .unwrap();
        let text: String = terminal
            .backend()
            .buffer()
            .content()
            .iter()
            .map(|c| c.symbol())
            .collect();
        for needle in [
            "prefix p_",
            "shm 3.0 MiB in 12 files",
            "ingest",
            "decode",
            "81 / 95",
            "late 3",
        ] {
            assert!(text.contains(needle), "{needle} missing");
        }
    }
}
