//! `cargo bench`: the kernel benchmark (the same cases as `dino-sd bench kernels --json`).

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dev = dino_sd::Device::new()?;
    let name = dev.info().name.clone();
    let quick = std::env::args().any(|a| a == "--quick");
    for r in dino_sd::bench::kernels(&dev, quick)? {
        println!("{}", r.json(&name));
    }
    Ok(())
}
