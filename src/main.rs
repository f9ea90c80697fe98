fn main() -> std::process::ExitCode {
    intersync::cli::main()
}
