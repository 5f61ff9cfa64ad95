//! One module per subcommand, each `run(args) -> Outcome`: resolve, plan, then run.

pub mod eval;
pub mod generate;
pub mod infer;
pub mod inspect;
pub mod merge;
pub mod scan;
pub mod serve;
pub mod train;
pub mod verify;

use crate::cli::{Cli, Command};

/// How a command ended when it did not fail outright.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// Everything asked for was done.
    Success,
    /// Finished, but some objects or samples were skipped (listed in the manifest).
    Partial,
}

impl Outcome {
    pub fn exit_code(self) -> u8 {
        match self {
            Outcome::Success => 0,
            Outcome::Partial => 3,
        }
    }
}

pub fn run(cli: Cli) -> anyhow::Result<Outcome> {
    quiet_headless_vulkan();
    match cli.command {
        Command::Generate(args) => generate::run(&args),
        Command::Inspect(args) => inspect::run(&args),
        Command::Scan(args) => scan::run(&args),
        Command::Train(args) => train::run(&args),
        Command::Eval(args) => eval::run(&args),
        Command::Verify(args) => verify::run(&args),
        Command::Merge(args) => merge::run(&args),
        Command::Infer(args) => infer::run(&args),
        Command::Serve(args) => serve::run(&args),
    }
}

/// Mesa's Vulkan loader probes for a Wayland display and prints "error: XDG_RUNTIME_DIR is
/// invalid or not set" on headless machines, where nothing is wrong. Point it at the temporary
/// folder before any thread or device exists; an existing value is left alone.
fn quiet_headless_vulkan() {
    if std::env::var_os("XDG_RUNTIME_DIR").is_none() {
        std::env::set_var("XDG_RUNTIME_DIR", std::env::temp_dir());
    }
}

/// The one line `main` prints for `err`: its message, then each cause that the message so far
/// does not already hold. Library errors name their source in their own message (`cannot read
/// PATH: REASON`) and also return it as their `source()`, so `{:#}` alone would say the reason
/// twice.
pub fn error_line(err: &anyhow::Error) -> String {
    let mut line = String::new();
    for cause in err.chain() {
        let text = cause.to_string();
        if line.is_empty() {
            line = text;
        } else if !line.contains(&text) {
            line.push_str(": ");
            line.push_str(&text);
        }
    }
    line
}

/// Whether `err` is the user's to fix (exit 2): a bad flag or config file, a cloud that cannot
/// be read as one, a run folder this khfarm cannot load. Anything else is a failure (exit 1).
pub fn is_usage(err: &anyhow::Error) -> bool {
    err.chain().any(|e| {
        e.is::<UsageError>()
            || e.is::<crate::learn::checkpoint::ForeignStage>()
            || e.is::<crate::learn::checkpoint::StartFromError>()
            || e.is::<crate::infer::cloud::CloudError>()
    })
}

/// Bad input from the user (a flag, a config file): `main` exits 2 for it, as for a flag
/// clap rejects, instead of 1 for a failure.
#[derive(Debug)]
pub struct UsageError(pub String);

impl UsageError {
    pub fn new(message: impl Into<String>) -> Self {
        Self(message.into())
    }
}

impl std::fmt::Display for UsageError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for UsageError {}

/// A store error as the command's error: a bad URL or missing credentials exit 2, the rest 1.
pub fn store_error(err: crate::store::StoreError) -> anyhow::Error {
    match err {
        crate::store::StoreError::Usage(m) => UsageError::new(m).into(),
        other => other.into(),
    }
}

impl From<crate::learn::train_config::ConfigFileError> for UsageError {
    fn from(err: crate::learn::train_config::ConfigFileError) -> Self {
        Self(err.to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    // A library error that names its source in its message and returns it as `source()`
    // (`CloudError::Io`) says the reason once; context above it and a cause it does not name
    // are kept, in order.
    #[test]
    fn an_error_line_says_each_cause_once() {
        let io = || std::io::Error::new(std::io::ErrorKind::NotFound, "No such file or directory (os error 2)");
        let err = anyhow::Error::new(crate::infer::cloud::CloudError::Io {
            path: "scan/fused.ply".into(),
            source: io(),
        });
        assert_eq!(
            error_line(&err),
            "cannot read scan/fused.ply: No such file or directory (os error 2)"
        );
        let err = anyhow::Error::new(io()).context("cannot open the run folder r");
        assert_eq!(
            error_line(&err),
            "cannot open the run folder r: No such file or directory (os error 2)"
        );
        let err = err.context("eval");
        assert_eq!(
            error_line(&err),
            "eval: cannot open the run folder r: No such file or directory (os error 2)"
        );
    }
}
