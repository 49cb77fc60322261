// mimalloc: the service allocates many small buffers per request from several threads, where
// glibc's malloc contends on its arena locks (measured with `bopah bench load`, see README).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> std::process::ExitCode {
    bopah::cli::main()
}
