//! `cargo bench`: the kernel benchmark, `dino-sd bench kernels --json` (its cases and figures are
//! the command's; `cargo bench -- --quick` for the short set).

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let quick = std::env::args().any(|a| a == "--quick");
    let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_dino-sd"));
    cmd.args(["bench", "kernels", "--json"]);
    if quick {
        cmd.arg("--quick");
    }
    let status = cmd.status()?;
    if !status.success() {
        return Err(format!("dino-sd bench kernels failed: {status}").into());
    }
    Ok(())
}
