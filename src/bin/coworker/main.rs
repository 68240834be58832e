//! The `coworker` command-line tool: thin handlers over the library.

mod cli;
mod commands;
mod progress;

use clap::Parser;
use coworker::pipeline::Outcome;
use std::process::ExitCode;

fn main() -> ExitCode {
    // A panic caught by the library's guard (a third-party decoder failing
    // on corrupt input) becomes an error naming the file; stay quiet for it.
    let default_hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        if !coworker::io::panic_guard::is_quiet() {
            default_hook(info);
        }
    }));
    let cli = cli::Cli::parse();
    match commands::run(cli) {
        Ok(Outcome::Ok) => ExitCode::SUCCESS,
        Ok(Outcome::Warnings) => ExitCode::from(3),
        Err(e) if broken_pipe(&e) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", chain_message(&e));
            ExitCode::from(1)
        }
    }
}

/// Output piped into `head` and closed early is not an error (as ripgrep does).
fn broken_pipe(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
    })
}

/// The error and its causes joined by ": ", skipping a cause whose text the
/// message already holds (library errors often print their source inline).
fn chain_message(e: &anyhow::Error) -> String {
    let mut msg = String::new();
    for c in e.chain() {
        let t = c.to_string();
        if msg.contains(&t) {
            continue;
        }
        if !msg.is_empty() {
            msg.push_str(": ");
        }
        msg.push_str(&t);
    }
    msg
}
