//! The command-line interface: clap arguments, config resolution, output
//! (human text or JSON Lines on stdout, notes and progress on stderr), and
//! the mapping of errors to exit codes. The only module that uses clap,
//! indicatif and anyhow.

mod args;
mod commands;
mod progress;

use std::process::ExitCode;

use clap::Parser;

pub use args::{Cli, Global};

/// Exit codes (ripgrep's convention).
pub const EXIT_BAD_INPUT: u8 = 1;
pub const EXIT_INTERNAL: u8 = 2;
pub const EXIT_INTERRUPTED: u8 = 130;

/// Parses the command line, runs the command, and returns its exit code.
pub fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            let code = if e.use_stderr() { EXIT_BAD_INPUT } else { 0 };
            let _ = e.print();
            return ExitCode::from(code);
        }
    };
    init_logging(&cli.global);
    let _ = ctrlc::set_handler(crate::progress::interrupt);
    let json = cli.global.json;
    match commands::dispatch(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            let code = exit_code(&e);
            let message = message(&e);
            eprintln!("error: {message}");
            if json {
                println!(
                    "{}",
                    serde_json::json!({"type": "error", "message": message, "exit_code": code})
                );
            }
            ExitCode::from(code)
        }
    }
}

/// The error and its causes on one line, `: ` between them, each said
/// once: many of the library's errors end their own text with their
/// source's and also return it as their `source`, so a cause the line
/// already ends with is left out.
fn message(e: &anyhow::Error) -> String {
    let mut line = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if line.ends_with(&text) {
            continue;
        }
        if !line.is_empty() {
            line.push_str(": ");
        }
        line.push_str(&text);
    }
    line
}

fn init_logging(g: &Global) {
    let level = if g.quiet {
        "error"
    } else {
        match g.verbose {
            0 => "warn",
            1 => "debug",
            _ => "trace",
        }
    };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(format!("lvrep={level}")));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .without_time()
        .try_init();
}

/// Bad input is 1, anything else 2, an interrupt 130, judged from the
/// library error at the root of the chain.
fn exit_code(e: &anyhow::Error) -> u8 {
    if crate::progress::interrupted() {
        return EXIT_INTERRUPTED;
    }
    for cause in e.chain() {
        let bad = if let Some(e) = cause.downcast_ref::<crate::stages::Error>() {
            Some(e.is_bad_input())
        } else if let Some(e) = cause.downcast_ref::<crate::dataset::Error>() {
            Some(e.is_bad_input())
        } else if let Some(e) = cause.downcast_ref::<crate::io::Error>() {
            Some(e.is_bad_input())
        } else if let Some(e) = cause.downcast_ref::<crate::pipeline::Error>() {
            Some(e.is_bad_input())
        } else if let Some(e) = cause.downcast_ref::<crate::cache::Error>() {
            Some(e.is_bad_input())
        } else if let Some(e) = cause.downcast_ref::<crate::sim::Error>() {
            Some(e.is_bad_input())
        } else if let Some(e) = cause.downcast_ref::<crate::policy::Error>() {
            Some(e.is_bad_input())
        } else if let Some(e) = cause.downcast_ref::<crate::env::EnvError>() {
            Some(e.is_bad_input())
        } else if let Some(e) = cause.downcast_ref::<crate::model::Error>() {
            Some(e.is_bad_input())
        } else if let Some(e) = cause.downcast_ref::<crate::policy::online::Error>() {
            Some(e.is_bad_input())
        } else if let Some(e) = cause.downcast_ref::<crate::report::regress::Error>() {
            Some(e.is_bad_input())
        } else if cause.is::<commands::RegressionError>() {
            Some(true)
        } else {
            cause.downcast_ref::<commands::UsageError>().map(|_| true)
        };
        if let Some(bad) = bad {
            return if bad { EXIT_BAD_INPUT } else { EXIT_INTERNAL };
        }
    }
    EXIT_INTERNAL
}

#[cfg(test)]
mod tests {
    use super::message;

    #[derive(Debug, thiserror::Error)]
    #[error("outer: {0}")]
    struct SaysItsSource(#[source] std::io::Error);

    #[test]
    fn an_error_line_says_each_cause_once() {
        let io = || std::io::Error::new(std::io::ErrorKind::NotFound, "no such file");
        // A cause that the error writes into its own text is not repeated,
        let e = anyhow::Error::new(SaysItsSource(io())).context("reading x.mcap");
        assert_eq!(message(&e), "reading x.mcap: outer: no such file");
        // one that it does not is added.
        let e = anyhow::Error::new(io()).context("reading x.mcap");
        assert_eq!(message(&e), "reading x.mcap: no such file");
    }
}
