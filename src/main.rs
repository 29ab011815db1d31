//! The `cgd` binary: a thin entry point over `cgd-cli`, which holds every command.
fn main() -> std::process::ExitCode {
    cgd_cli::main()
}
