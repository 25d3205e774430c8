//! The `lvrep` binary: parse, dispatch, map the outcome to an exit code
//! (0 success, 1 bad input, 2 internal error, 130 interrupted).

use std::process::ExitCode;

fn main() -> ExitCode {
    lvrep::cli::main()
}
