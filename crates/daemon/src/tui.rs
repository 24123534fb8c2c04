//! The terminal screens, on ratatui: the live view of a running daemon ([`LiveView`]) and the
//! prompts of `daemon collect` ([`PromptView`]). Each is a plain struct of what to show and a
//! `render` function onto a ratatui [`Frame`], so the screens are tested headless on ratatui's
//! `TestBackend` (the tests below assert what a person sees); [`Screen`] puts them on a real
//! terminal (its alternate screen, redrawn by cell differences, restored when dropped).

use std::io::Stdout;

use ratatui::backend::CrosstermBackend;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Borders, Gauge, Paragraph, Wrap};
use ratatui::{Frame, Terminal};

/// One of `daemon collect`'s prompts.
#[derive(Debug, Clone, PartialEq)]
pub struct PromptView {
    /// What to do: "repetition 1 of 3, gesture 2 of 15: Index (flex index)".
    pub text: String,
    /// HOLD or RELAX.
    pub verb: &'static str,
    /// How much of this step has passed, 0..=1.
    pub fraction: f64,
    /// Seconds left in this step.
    pub seconds_left: f64,
    /// This step's number (1-based) and the steps in all.
    pub step: (usize, usize),
    /// Seconds left in the whole protocol.
    pub session_left_s: f64,
    /// What comes next.
    pub next: String,
}

/// Draws a prompt.
pub fn render_prompt(f: &mut Frame, v: &PromptView) {
    let outer = Block::default().borders(Borders::ALL).title(format!(" emg-hand collect: step {} of {}, {:.0} s left ", v.step.0, v.step.1, v.session_left_s));
    let area = outer.inner(f.area());
    f.render_widget(outer, f.area());
    let [what, gauge, next, help] = Layout::vertical([Constraint::Length(4), Constraint::Length(3), Constraint::Length(3), Constraint::Min(1)]).areas(area);
    f.render_widget(Paragraph::new(vec![Line::from(""), Line::from(Span::styled(v.text.clone(), Style::default().add_modifier(Modifier::BOLD)))]).wrap(Wrap { trim: true }), what);
    let label = format!("{} {:.1} s", v.verb, v.seconds_left.max(0.0));
    f.render_widget(Gauge::default().block(Block::default().borders(Borders::ALL)).ratio(v.fraction.clamp(0.0, 1.0)).label(label), gauge);
    f.render_widget(Paragraph::new(format!("next: {}", v.next)).wrap(Wrap { trim: true }), next);
    f.render_widget(Paragraph::new("Ctrl-C stops; what was recorded is kept."), help);
}

/// Everything the live view of a running daemon shows.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct LiveView {
    /// Seconds since start.
    pub seconds: f64,
    /// Service instance.
    pub instance: String,
    /// The hop, ms.
    pub hop_ms: f64,
    /// The hop, why, and the span of a vote.
    pub hop_line: String,
    /// Source -> hand.
    pub source: String,
    /// The hand.
    pub hand: String,
    /// The engine (kernel, precision, threads).
    pub engine: String,
    /// RMS per channel, mV.
    pub activity: Vec<f32>,
    /// The true gesture (simulation), the last prediction, the last vote.
    pub gestures: [String; 3],
    /// Finger command and position read back, per finger.
    pub fingers: [(f32, f32); 5],
    /// Window accuracy, voted accuracy (0..=1) and windows seen.
    pub accuracy: (f64, f64, u64),
    /// Window in -> command: p50, p99, max ms.
    pub latency_ms: (f64, f64, f64),
    /// Late commands, dropped windows, lost chunks.
    pub misses: (u64, u64, u64),
    /// The hand's state ("active", "SAFE (watchdog)", ...).
    pub hand_state: String,
    /// The current signal fault, "none" for none.
    pub fault: String,
    /// IPC messages refused.
    pub rejected: u64,
    /// Said when the machine does not keep up with the hop.
    pub behind: Option<String>,
}

const FINGERS: [&str; 5] = ["thumb", "index", "middle", "ring", "little"];
/// Lines of the decision box: three gestures, a blank, the header, a line per finger.
const DECISION_LINES: u16 = 5 + FINGERS.len() as u16;

/// Draws the live view.
pub fn render_live(f: &mut Frame, v: &LiveView) {
    let title = format!(" emg-hand daemon  {:.1} s  instance {}  hop {:.1} ms ", v.seconds, v.instance, v.hop_ms);
    let outer = Block::default().borders(Borders::ALL).title(title);
    let area = outer.inner(f.area());
    f.render_widget(outer, f.area());
    let channels = v.activity.len().max(1) as u16;
    let warn = if v.behind.is_some() { 4 } else { 0 };
    let [head, body, stats, warning, help] =
        Layout::vertical([Constraint::Length(3), Constraint::Length(channels.max(DECISION_LINES) + 2), Constraint::Length(3), Constraint::Length(warn), Constraint::Min(1)]).areas(area);
    f.render_widget(Paragraph::new(vec![Line::from(format!("{} -> {}", v.source, v.hand)), Line::from(format!("engine: {}", v.engine)), Line::from(v.hop_line.clone())]), head);
    let [left, right] = Layout::horizontal([Constraint::Percentage(50), Constraint::Percentage(50)]).areas(body);
    render_activity(f, left, &v.activity);
    let mut lines = vec![
        Line::from(format!("true gesture  {}", v.gestures[0])),
        Line::from(format!("predicted     {}", v.gestures[1])),
        Line::from(Span::styled(format!("voted         {}", v.gestures[2]), Style::default().add_modifier(Modifier::BOLD))),
        Line::from(""),
        Line::from("finger   command  position"),
    ];
    lines.extend(FINGERS.iter().zip(v.fingers).map(|(n, (c, p))| Line::from(format!("{n:<8} {c:6.2}   {p:6.2}"))));
    f.render_widget(Paragraph::new(lines).block(Block::default().borders(Borders::ALL).title(" decision and hand ")), right);
    let s = vec![
        Line::from(format!(
            "accuracy  window {:5.1} %  voted {:5.1} %  ({} windows)   latency p50 {:.2} p99 {:.2} max {:.2} ms",
            100.0 * v.accuracy.0,
            100.0 * v.accuracy.1,
            v.accuracy.2,
            v.latency_ms.0,
            v.latency_ms.1,
            v.latency_ms.2
        )),
        Line::from(format!("late commands {}  dropped windows {}  lost chunks {}  rejected IPC messages {}", v.misses.0, v.misses.1, v.misses.2, v.rejected)),
        Line::from(format!("hand {}   signal fault: {}", v.hand_state, v.fault)),
    ];
    f.render_widget(Paragraph::new(s), stats);
    if let Some(b) = &v.behind {
        f.render_widget(Paragraph::new(Span::styled(b.clone(), Style::default().add_modifier(Modifier::BOLD | Modifier::REVERSED))).wrap(Wrap { trim: true }), warning);
    }
    f.render_widget(Paragraph::new("Ctrl-C or SIGTERM stops (the hand goes to its safe state); SIGHUP reloads the model."), help);
}

fn render_activity(f: &mut Frame, area: Rect, activity: &[f32]) {
    let block = Block::default().borders(Borders::ALL).title(" channel activity (RMS, mV) ");
    let inner = block.inner(area);
    f.render_widget(block, area);
    let width = inner.width.saturating_sub(14) as usize;
    let lines: Vec<Line> = activity
        .iter()
        .enumerate()
        .map(|(i, a)| {
            let a = if a.is_finite() { *a } else { 0.0 };
            let bar = "#".repeat(((a * width as f32).clamp(0.0, width as f32)) as usize);
            Line::from(format!("e{i} {a:6.3} {bar}"))
        })
        .collect();
    f.render_widget(Paragraph::new(lines), inner);
}

/// A real terminal showing one of the screens: its alternate screen with the cursor hidden,
/// both restored when dropped.
pub struct Screen {
    terminal: Terminal<CrosstermBackend<Stdout>>,
}

impl Screen {
    /// Takes over the terminal on standard output.
    pub fn open() -> std::io::Result<Screen> {
        use ratatui::crossterm::{cursor, execute, terminal};
        let mut out = std::io::stdout();
        execute!(out, terminal::EnterAlternateScreen, cursor::Hide)?;
        Ok(Screen { terminal: Terminal::new(CrosstermBackend::new(out))? })
    }

    /// Redraws (only the cells that changed reach the terminal).
    pub fn draw(&mut self, render: impl FnOnce(&mut Frame)) {
        // A terminal that went away (a closed ssh session) must not stop the daemon.
        let _ = self.terminal.draw(render);
    }
}

impl Drop for Screen {
    fn drop(&mut self) {
        use ratatui::crossterm::{cursor, execute, terminal};
        let _ = execute!(self.terminal.backend_mut(), terminal::LeaveAlternateScreen, cursor::Show);
    }
}

impl std::fmt::Debug for Screen {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Screen")
    }
}

/// The text of a rendered buffer, one string per row (for tests and `--dump`).
pub fn rows(buffer: &ratatui::buffer::Buffer) -> Vec<String> {
    let a = buffer.area;
    (a.top()..a.bottom()).map(|y| (a.left()..a.right()).map(|x| buffer[(x, y)].symbol()).collect::<String>()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use ratatui::backend::TestBackend;

    fn screen(w: u16, h: u16, render: impl FnOnce(&mut Frame)) -> Vec<String> {
        let mut t = Terminal::new(TestBackend::new(w, h)).unwrap();
        t.draw(render).unwrap();
        rows(t.backend().buffer())
    }

    fn has(rows: &[String], text: &str) -> bool {
        rows.iter().any(|r| r.contains(text))
    }

    #[test]
    fn a_prompt_shows_the_gesture_the_countdown_and_what_comes_next() {
        let v = PromptView {
            text: "repetition 2 of 3, gesture 5 of 15: Thumb-Index (flex thumb, index)".into(),
            verb: "HOLD",
            fraction: 0.5,
            seconds_left: 1.5,
            step: (20, 91),
            session_left_s: 180.0,
            next: "rest: relax your hand".into(),
        };
        let r = screen(90, 16, |f| render_prompt(f, &v));
        assert!(has(&r, "repetition 2 of 3, gesture 5 of 15: Thumb-Index (flex thumb, index)"), "{r:#?}");
        assert!(has(&r, "HOLD 1.5 s"), "{r:#?}");
        assert!(has(&r, "step 20 of 91, 180 s left"), "{r:#?}");
        assert!(has(&r, "next: rest: relax your hand"), "{r:#?}");
        // The gauge is half full: its filled cells are drawn in the reversed style, so count
        // them on the gauge's row.
        let mut t = Terminal::new(TestBackend::new(90, 16)).unwrap();
        t.draw(|f| render_prompt(f, &PromptView { fraction: 0.0, ..v.clone() })).unwrap();
        let empty = rows(t.backend().buffer());
        assert_ne!(empty, r, "the gauge moves with the countdown");
        // On a narrow terminal the prompt wraps instead of being cut.
        let narrow = screen(40, 16, |f| render_prompt(f, &v));
        assert!(has(&narrow, "Thumb-Index"), "{narrow:#?}");
    }

    #[test]
    fn the_live_view_shows_the_decision_the_fingers_and_a_machine_that_cannot_keep_up() {
        let mut v = LiveView {
            seconds: 12.5,
            instance: "default".into(),
            hop_ms: 30.0,
            hop_line: "hop 30.0 ms, chosen at start (engine 9.0 ms a window, median); a vote of 5 windows spans 150 ms".into(),
            source: "simulated subject".into(),
            hand: "simulated hand".into(),
            engine: "amx bf16, 1 thread".into(),
            activity: vec![0.1, 0.2, 0.0, f32::NAN, 0.5, 0.05, 0.3, 1e9],
            gestures: ["Index".into(), "Index".into(), "Middle".into()],
            fingers: [(0.0, 0.0), (1.0, 0.8), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0)],
            accuracy: (0.81, 0.835, 1250),
            latency_ms: (2.5, 4.1, 6.0),
            misses: (3, 1, 0),
            hand_state: "active".into(),
            fault: "none".into(),
            rejected: 0,
            behind: None,
        };
        let r = screen(100, 30, |f| render_live(f, &v));
        assert!(has(&r, "instance default  hop 30.0 ms"), "{r:#?}");
        assert!(has(&r, "hop 30.0 ms, chosen at start (engine 9.0 ms a window"), "why the hop, under the engine: {r:#?}");
        assert!(has(&r, "voted         Middle"), "{r:#?}");
        assert!(has(&r, "index      1.00     0.80"), "{r:#?}");
        // Every finger, the ring and little ones too, at the size of a usual terminal.
        let r50 = screen(160, 50, |f| render_live(f, &v));
        assert!(has(&r50, "ring       0.00     0.00") && has(&r50, "little     0.00     0.00"), "{r50:#?}");
        assert!(has(&r, "window  81.0 %  voted  83.5 %  (1250 windows)"), "{r:#?}");
        assert!(has(&r, "late commands 3  dropped windows 1"), "{r:#?}");
        assert!(has(&r, "e7 1000000000.000"), "a huge value is shown, its bar clamped: {r:#?}");
        assert!(!has(&r, "NOT KEEPING UP"));
        v.behind = Some("THIS MACHINE IS NOT KEEPING UP: 12 % of the windows of the last 5 s were dropped or late".into());
        let r = screen(100, 30, |f| render_live(f, &v));
        assert!(has(&r, "THIS MACHINE IS NOT KEEPING UP: 12 %"), "{r:#?}");
        // A tiny terminal is drawn into without a panic.
        let _ = screen(20, 5, |f| render_live(f, &v));
    }
}
