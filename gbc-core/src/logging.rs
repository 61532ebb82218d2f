//! tracing initialization with an env filter, and indicatif progress bars.
//!
//! `RUST_LOG` selects what is logged (default `info`); `GBC_LOG_FORMAT=json` is not offered:
//! plain text to stderr keeps stdout free for the JSON that CLIs and benchmarks print.

use indicatif::{ProgressBar, ProgressStyle};
use tracing_subscriber::EnvFilter;

/// Installs the global subscriber once; later calls are no-ops (tests call it freely).
pub fn init_logging() {
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .try_init();
}

/// A progress bar on stderr with position, rate and ETA. Hidden automatically when stderr is
/// not a terminal (CI logs), so callers need not check.
pub fn progress_bar(len: u64, message: impl Into<String>) -> ProgressBar {
    let bar = ProgressBar::new(len);
    let style = ProgressStyle::with_template(
        "{msg:>12} [{elapsed_precise}] {bar:32.cyan/blue} {pos}/{len} ({per_sec}, eta {eta})",
    )
    .unwrap_or_else(|_| ProgressStyle::default_bar());
    bar.set_style(style.progress_chars("=> "));
    bar.set_message(message.into());
    bar
}
