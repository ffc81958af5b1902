//! A progress bar on stderr (the `indicatif` crate), drawn only when
//! enabled and stderr is a terminal; it never touches results.

use std::io::IsTerminal;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// A progress bar over a known number of items, safe to tick from any
/// thread.
pub struct Progress {
    bar: ProgressBar,
}

impl Progress {
    /// A bar labelled `label` over `total` items; hidden unless `enabled`
    /// and stderr is a terminal.
    pub fn new(label: &str, total: usize, enabled: bool) -> Progress {
        let target = if enabled && std::io::stderr().is_terminal() {
            ProgressDrawTarget::stderr()
        } else {
            ProgressDrawTarget::hidden()
        };
        let bar = ProgressBar::with_draw_target(Some(total as u64), target);
        if let Ok(style) = ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} {eta}") {
            bar.set_style(style.progress_chars("#>-"));
        }
        bar.set_message(label.to_string());
        Progress { bar }
    }

    /// Count one finished item.
    pub fn tick(&self) {
        self.bar.inc(1);
    }

    /// Items counted so far.
    pub fn done(&self) -> u64 {
        self.bar.position()
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        self.bar.finish();
    }
}
