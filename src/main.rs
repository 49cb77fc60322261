fn main() -> std::process::ExitCode {
    bopah::cli::main()
}
