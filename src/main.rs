//! The `dino-sd` command line; everything it runs is in the library (`dino_sd::cli`).

fn main() -> anyhow::Result<()> {
    dino_sd::cli::main()
}
