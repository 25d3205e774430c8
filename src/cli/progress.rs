//! indicatif behind the library's `Progress` trait: bars on stderr when it
//! is a terminal; when it is not (a log file, CI), a plain line per task at
//! most once a minute (its label, position and last message), so that
//! hours of work still say where they are. Neither with `-q` or with
//! `--no-progress`.

use std::io::{IsTerminal, Write};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use crate::progress::{NoProgress, Progress, Task};
use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};

/// How often a task writes its line when stderr is not a terminal.
const LINE_EVERY: Duration = Duration::from_secs(60);

pub struct Bars {
    mode: Mode,
}

enum Mode {
    Off,
    Bars(MultiProgress),
    Lines,
}

impl Bars {
    pub fn new(enabled: bool) -> Self {
        let mode = match (enabled, std::io::stderr().is_terminal()) {
            (false, _) => Mode::Off,
            (true, true) => {
                Mode::Bars(MultiProgress::with_draw_target(ProgressDrawTarget::stderr()))
            }
            (true, false) => Mode::Lines,
        };
        Bars { mode }
    }
}

struct Bar(ProgressBar);

impl Task for Bar {
    fn inc(&self, n: u64) {
        self.0.inc(n);
    }
    fn set_message(&self, msg: String) {
        self.0.set_message(msg);
    }
    fn finish(&self) {
        self.0.finish_and_clear();
    }
}

/// A task's progress as lines: `label: pos/total (elapsed) message`, at
/// most once every `every` and never before `every` has passed (a short
/// task writes nothing).
struct Lines<W: Write + Send> {
    label: String,
    total: Option<u64>,
    every: Duration,
    started: Instant,
    state: Mutex<LineState<W>>,
}

struct LineState<W> {
    pos: u64,
    message: String,
    last: Instant,
    out: W,
}

impl<W: Write + Send> Lines<W> {
    fn new(label: &str, total: Option<u64>, every: Duration, out: W) -> Self {
        let started = Instant::now();
        Lines {
            label: label.to_string(),
            total,
            every,
            started,
            state: Mutex::new(LineState {
                pos: 0,
                message: String::new(),
                last: started,
                out,
            }),
        }
    }

    fn update(&self, f: impl FnOnce(&mut LineState<W>)) {
        let Ok(mut s) = self.state.lock() else {
            return;
        };
        f(&mut s);
        if s.last.elapsed() < self.every {
            return;
        }
        s.last = Instant::now();
        let pos = match self.total {
            Some(t) => format!("{}/{t}", s.pos),
            None => s.pos.to_string(),
        };
        let line = format!(
            "{}: {pos} ({:.0} s) {}",
            self.label,
            self.started.elapsed().as_secs_f64(),
            s.message
        );
        // Progress is best effort: a closed stderr must not stop the work.
        let _ = writeln!(s.out, "{}", line.trim_end());
    }
}

impl<W: Write + Send> Task for Lines<W> {
    fn inc(&self, n: u64) {
        self.update(|s| s.pos += n);
    }
    fn set_message(&self, msg: String) {
        self.update(|s| s.message = msg);
    }
    fn finish(&self) {}
}

impl Progress for Bars {
    fn task(&self, label: &str, total: Option<u64>) -> Box<dyn Task> {
        let multi = match &self.mode {
            Mode::Off => return NoProgress.task(label, total),
            Mode::Lines => {
                return Box::new(Lines::new(label, total, LINE_EVERY, std::io::stderr()));
            }
            Mode::Bars(multi) => multi,
        };
        let bar = match total {
            Some(n) => ProgressBar::new(n).with_style(
                ProgressStyle::with_template(
                    "{prefix} [{bar:30}] {human_pos}/{human_len} {per_sec} eta {eta} {msg}",
                )
                .unwrap_or_else(|_| ProgressStyle::default_bar())
                .progress_chars("=> "),
            ),
            None => ProgressBar::new_spinner().with_style(
                ProgressStyle::with_template("{prefix} {spinner} {human_pos} {per_sec} {msg}")
                    .unwrap_or_else(|_| ProgressStyle::default_spinner()),
            ),
        };
        let bar = multi.add(bar.with_prefix(label.to_string()));
        bar.enable_steady_tick(Duration::from_millis(200));
        Box::new(Bar(bar))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The lines written so far.
    fn written(t: &Lines<Vec<u8>>) -> Vec<String> {
        let s = t.state.lock().unwrap();
        String::from_utf8(s.out.clone())
            .unwrap()
            .lines()
            .map(|l| l.to_string())
            .collect()
    }

    #[test]
    fn lines_say_the_position_and_the_last_message() {
        let t = Lines::new("online x (sac)", Some(10), Duration::ZERO, Vec::new());
        t.inc(3);
        t.set_message("step 3: return 1.5".into());
        let lines = written(&t);
        assert_eq!(lines.len(), 2, "{lines:?}");
        assert!(
            lines[0].starts_with("online x (sac): 3/10 ("),
            "{}",
            lines[0]
        );
        assert!(lines[0].ends_with(" s)"), "{}", lines[0]);
        assert!(
            lines[1].starts_with("online x (sac): 3/10 ("),
            "{}",
            lines[1]
        );
        assert!(lines[1].ends_with(" s) step 3: return 1.5"), "{}", lines[1]);
    }

    #[test]
    fn lines_wait_for_their_interval() {
        let t = Lines::new("fit", None, Duration::from_secs(3600), Vec::new());
        t.inc(5);
        t.set_message("epoch 1".into());
        t.finish();
        assert!(written(&t).is_empty());
    }
}
