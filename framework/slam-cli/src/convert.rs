//! `slam convert INPUT OUTPUT.mcap`: a ROS log rewritten as a rosbag2-style MCAP file, which
//! reads several times faster than a bz2-compressed ROS1 bag (docs/performance.md).

use std::path::PathBuf;
use std::time::Instant;

use clap::Args;
use slam_io::Compression;

#[derive(Args, Clone, Debug)]
pub struct ConvertArgs {
    /// The log: ROS1 bag, MCAP file, rosbag2 directory or sqlite3 file.
    pub input: PathBuf,
    /// The MCAP file to write (atomically; never the input).
    pub output: PathBuf,
    /// Chunk compression: zstd, lz4 or none.
    #[arg(long, value_name = "zstd|lz4|none", default_value = "zstd")]
    pub compression: Compression,
}

/// Converts and prints what was written and what was dropped.
pub fn convert(a: &ConvertArgs) -> Result<(), String> {
    if !a.input.exists() {
        return Err(slam_core::datasets::missing_file("INPUT", &a.input));
    }
    if a.output.extension().is_none_or(|e| e != "mcap") {
        return Err(format!(
            "{}: the output must be an .mcap file",
            a.output.display()
        ));
    }
    let t = Instant::now();
    let c = slam_io::convert(&a.input, &a.output, a.compression).map_err(|e| e.to_string())?;
    println!(
        "{} {} → {} ({:.2} MB, {:?} chunks) in {:.3} s",
        c.format,
        a.input.display(),
        a.output.display(),
        c.bytes as f64 / 1e6,
        a.compression,
        t.elapsed().as_secs_f64()
    );
    for (name, type_name, n) in &c.topics {
        println!("  {name} [{type_name}]: {n} messages");
    }
    for (name, type_name, n) in &c.dropped {
        println!("  dropped {name} [{type_name}]: {n} messages (a type the reader does not use)");
    }
    for n in &c.notes {
        if n.contains("cut off") {
            println!("note: {n}");
        }
    }
    Ok(())
}
