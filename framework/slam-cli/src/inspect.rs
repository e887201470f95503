//! `slam inspect LOG`: read a log the way `slam run` reads it, check it, summarise it and say
//! how long reading took.

use std::path::PathBuf;
use std::time::Instant;

use clap::Args;
use slam_io::{ReadOptions, detect_format, prepare, read_raw_with_streams};

#[derive(Args, Clone, Debug)]
pub struct InspectArgs {
    /// The log: ROS1 bag, MCAP file, rosbag2 directory or sqlite3 file, CARMEN log (plain or gzip'd).
    pub log: PathBuf,
    /// LaserScan topic (auto-detected when the log has one).
    #[arg(long)]
    pub scan_topic: Option<String>,
    /// Odometry topic (auto-detected when the log has one).
    #[arg(long)]
    pub odom_topic: Option<String>,
    /// Read as recorded: none of the input corrections `slam run` detects and applies
    /// (acquisition order, beam angles, odometry direction, scan delay).
    #[arg(long)]
    pub as_recorded: bool,
}

/// Reads, checks and summarises the log; an unreadable or malformed log is an error of one
/// line naming the file and where in it (byte or line).
pub fn inspect(a: &InspectArgs) -> Result<(), String> {
    if !a.log.exists() {
        return Err(slam_core::datasets::missing_file("LOG", &a.log));
    }
    let base = if a.as_recorded {
        ReadOptions::as_recorded()
    } else {
        ReadOptions::default()
    };
    let opts = ReadOptions {
        scan_topic: a.scan_topic.clone(),
        odom_topic: a.odom_topic.clone(),
        ..base
    };
    let format = detect_format(&a.log).map_err(|e| e.to_string())?;
    let bytes = if a.log.is_dir() {
        None
    } else {
        std::fs::metadata(&a.log).ok().map(|m| m.len())
    };
    let t = Instant::now();
    let (mut log, streams) = read_raw_with_streams(&a.log, &opts).map_err(|e| e.to_string())?;
    let read = t.elapsed().as_secs_f64();
    let t = Instant::now();
    prepare(&mut log, &opts).map_err(|e| e.to_string())?;
    let corrections = t.elapsed().as_secs_f64();
    let summary = slam_io::inspect::summarize(&log);
    println!("{}", log.source);
    let size = bytes.map_or(String::new(), |b| format!(", {:.2} MB", b as f64 / 1e6));
    println!(
        "format: {format:?}{size}; read in {read:.3} s, input corrections detected in {corrections:.3} s"
    );
    println!("streams:");
    for s in &streams {
        println!("  {} [{}]: {} messages", s.name, s.type_name, s.messages);
    }
    println!("{summary}");
    println!(
        "laser offset on the base: x {:.3} m, y {:.3} m, yaw {:.2}°",
        log.laser_offset.x,
        log.laser_offset.y,
        log.laser_offset.theta.to_degrees()
    );
    for n in &log.notes {
        println!("note: {n}");
    }
    Ok(())
}
