use clap::Parser;

fn main() -> std::process::ExitCode {
    // Before anything else: a build for x86-64-v3 on an older processor stops here with a
    // message, not later with SIGILL.
    if let Err(msg) = granava::cpu::check() {
        use std::io::Write;
        // Where standard error itself fails there is nobody left to tell: the exit code says it.
        let _ = std::io::stderr().write_all(msg.as_bytes());
        return std::process::ExitCode::FAILURE;
    }
    let cli = granava::cli::Cli::parse();
    granava::io::interrupt::install();
    match granava::cli::main_with(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e)
            if e.downcast_ref::<granava::io::interrupt::Interrupted>()
                .is_some() =>
        {
            eprintln!("{e}");
            std::process::ExitCode::from(granava::io::interrupt::EXIT_STATUS)
        }
        Err(e) => {
            eprintln!("error: {e}");
            for cause in e.chain().skip(1) {
                eprintln!("  caused by: {cause}");
            }
            std::process::ExitCode::FAILURE
        }
    }
}
