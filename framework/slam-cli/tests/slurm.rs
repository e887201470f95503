//! `slam sweep --slurm` on a real single-node Slurm cluster started by the test (munged,
//! slurmctld, slurmd on localhost; see docs/slurm.md). Skipped with a message where Slurm is
//! not installed, except under CI (`CI` set), where that is a failure.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

mod common;
use common::{repo, slam};

fn have(cmd: &str) -> bool {
    ["/usr/sbin", "/usr/bin", "/sbin", "/bin"]
        .iter()
        .any(|d| Path::new(d).join(cmd).exists())
}

fn output(cmd: &mut Command) -> (bool, String) {
    let o = cmd.stdin(Stdio::null()).output().expect("command runs");
    (
        o.status.success(),
        String::from_utf8_lossy(&o.stdout).into_owned() + &String::from_utf8_lossy(&o.stderr),
    )
}

fn kill(pid: u32) {
    let _ = Command::new("kill").arg(pid.to_string()).status();
}

/// The cluster's daemons; stopped in the order Slurm needs, by process id, on drop.
struct Cluster {
    conf: PathBuf,
    munged: Option<u32>,
    ctld: Option<Child>,
    slurmd: Option<Child>,
}

impl Cluster {
    fn cmd(&self, program: &str) -> Command {
        let mut c = Command::new(program);
        c.env("SLURM_CONF", &self.conf);
        c
    }

    fn start(dir: &Path) -> Cluster {
        for d in ["state", "spool", "log"] {
            std::fs::create_dir_all(dir.join(d)).unwrap();
        }
        let conf = dir.join("slurm.conf");
        let mem_kib: u64 = std::fs::read_to_string("/proc/meminfo")
            .unwrap()
            .lines()
            .find_map(|l| l.strip_prefix("MemTotal:"))
            .and_then(|v| v.split_whitespace().next()?.parse().ok())
            .unwrap();
        let host = String::from_utf8(Command::new("hostname").arg("-s").output().unwrap().stdout)
            .unwrap()
            .trim()
            .to_owned();
        let d = dir.display();
        std::fs::write(
            &conf,
            format!(
                "ClusterName=ci\nSlurmctldHost={host}(127.0.0.1)\nSlurmUser=root\nSlurmdUser=root\n\
                 AuthType=auth/munge\nCredType=cred/munge\nMpiDefault=none\n\
                 ProctrackType=proctrack/linuxproc\nTaskPlugin=task/none\n\
                 AccountingStorageType=accounting_storage/none\nJobAcctGatherType=jobacct_gather/none\n\
                 SelectType=select/cons_tres\nSelectTypeParameters=CR_Core_Memory\nDefMemPerCPU=512\n\
                 SchedulerType=sched/backfill\nSchedulerParameters=batch_sched_delay=0\n\
                 ReturnToService=2\nEnforcePartLimits=ALL\nSlurmdParameters=config_overrides\n\
                 StateSaveLocation={d}/state\nSlurmdSpoolDir={d}/spool\n\
                 SlurmctldPidFile={d}/slurmctld.pid\nSlurmdPidFile={d}/slurmd.pid\n\
                 SlurmctldLogFile={d}/log/slurmctld.log\nSlurmdLogFile={d}/log/slurmd.log\n\
                 SlurmctldPort=6817\nSlurmdPort=6818\n\
                 NodeName={host} NodeAddr=127.0.0.1 CPUs=2 RealMemory={} State=UNKNOWN\n\
                 PartitionName=debug Nodes=ALL Default=YES MaxTime=INFINITE State=UP\n",
                mem_kib * 9 / 10 / 1024
            ),
        )
        .unwrap();
        let mut cluster = Cluster {
            conf,
            munged: None,
            ctld: None,
            slurmd: None,
        };
        // munged: its socket directory is made by systemd-tmpfiles elsewhere; it runs as
        // the munge user and daemonizes, leaving its pid in a file.
        let pidfile = Path::new("/run/munge/munged.pid");
        let running = std::fs::read_to_string(pidfile)
            .ok()
            .and_then(|p| p.trim().parse::<u32>().ok())
            .filter(|p| Path::new(&format!("/proc/{p}")).exists());
        assert!(
            running.is_none(),
            "munged is already running (pid {running:?}): stop the earlier cluster first"
        );
        let ok = Command::new("install")
            .args([
                "-d",
                "-o",
                "munge",
                "-g",
                "munge",
                "-m",
                "0755",
                "/run/munge",
            ])
            .status()
            .unwrap()
            .success();
        assert!(ok, "cannot create /run/munge");
        let (ok, text) =
            output(Command::new("runuser").args(["-u", "munge", "--", "/usr/sbin/munged"]));
        assert!(ok, "munged: {text}");
        cluster.munged = std::fs::read_to_string(pidfile)
            .ok()
            .and_then(|p| p.trim().parse().ok());
        let conf = cluster.conf.clone();
        let daemon = |program: &str, args: &[&str], log: &str| -> Child {
            let log = std::fs::File::create(dir.join("log").join(log)).unwrap();
            let mut c = Command::new(program);
            c.env("SLURM_CONF", &conf);
            c.args(args)
                .stdin(Stdio::null())
                .stdout(log.try_clone().unwrap())
                .stderr(log);
            std::os::unix::process::CommandExt::process_group(&mut c, 0);
            c.spawn().unwrap_or_else(|e| panic!("{program}: {e}"))
        };
        cluster.ctld = Some(daemon(
            "/usr/sbin/slurmctld",
            &["-D", "-c"],
            "slurmctld.stdout",
        ));
        cluster.slurmd = Some(daemon("/usr/sbin/slurmd", &["-D"], "slurmd.stdout"));
        let t0 = Instant::now();
        loop {
            let (_, text) = output(cluster.cmd("sinfo").args(["-h", "-o", "%T"]));
            if text.lines().any(|l| l.trim() == "idle") {
                break;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(40),
                "the node did not come up: {text}"
            );
            std::thread::sleep(Duration::from_millis(200));
        }
        cluster
    }

    /// Tasks of `job` still queued or running.
    fn queued(&self, job: &str) -> Vec<(String, String)> {
        let (_, text) = output(self.cmd("squeue").args(["-h", "-j", job, "-o", "%i %T"]));
        text.lines()
            .filter_map(|l| {
                let (a, b) = l.trim().split_once(' ')?;
                Some((a.to_owned(), b.to_owned()))
            })
            .collect()
    }

    fn wait(&self, job: &str) {
        let t0 = Instant::now();
        while !self.queued(job).is_empty() {
            assert!(
                t0.elapsed() < Duration::from_secs(90),
                "job {job} did not finish"
            );
            std::thread::sleep(Duration::from_millis(200));
        }
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        // Jobs first, while the daemons are up; then slurmd, slurmctld, munged.
        let _ = self.cmd("scancel").args(["--user=root"]).status();
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(20) {
            let (_, text) = output(self.cmd("squeue").arg("-h"));
            if text.trim().is_empty() {
                break;
            }
            std::thread::sleep(Duration::from_millis(200));
        }
        for child in [self.slurmd.take(), self.ctld.take()].into_iter().flatten() {
            let mut child = child;
            kill(child.id());
            let _ = child.wait();
        }
        if let Some(p) = self.munged.take() {
            kill(p);
        }
    }
}

/// A sweep over `pipelines` (file in pipelines/, label) × the office and corridor worlds
/// (`max_scans` each) × seeds 1 and 2.
/// A sweep of `pipelines` (file, label, overrides as a TOML array or "") on both simulated
/// worlds.
fn sweep_file(dir: &Path, name: &str, pipelines: &[(&str, &str, &str)], max_scans: u32) -> PathBuf {
    let p = repo().join("pipelines");
    let path = dir.join(format!("{name}.toml"));
    let mut text = format!("name = \"{name}\"\nseeds = [1, 2]\n");
    for (file, label, set) in pipelines {
        text += &format!(
            "[[pipeline]]\nfile = \"{}\"\nlabel = \"{label}\"\n",
            p.join(file).display()
        );
        if !set.is_empty() {
            text += &format!("set = {set}\n");
        }
    }
    for world in ["office", "corridor"] {
        text += &format!("[[dataset]]\ninput = \"sim:{world}\"\nmax_scans = {max_scans}\n");
    }
    std::fs::write(&path, text).unwrap();
    path
}

/// `sweep` run locally in one process, into `out`.
fn local_sweep(sweep: &Path, out: &Path) {
    let (ok, text) = output(
        slam()
            .arg("sweep")
            .arg(sweep)
            .arg("--out")
            .arg(out)
            .args(["--jobs", "2"]),
    );
    assert!(ok, "{text}");
}

fn csv_without_resources(dir: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(dir.join("results.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let resources = [
        "wall_seconds",
        "run_seconds",
        "seconds_per_scan",
        "peak_memory_mib",
    ];
    let keep: Vec<usize> = (0..header.len())
        .filter(|&i| !resources.contains(&header[i]))
        .collect();
    std::iter::once(header.join(","))
        .chain(lines.map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            keep.iter().map(|&i| f[i]).collect::<Vec<_>>().join(",")
        }))
        .collect()
}

fn stored(dir: &Path) -> usize {
    std::fs::read_dir(dir.join("runs"))
        .map(|d| {
            d.filter_map(Result::ok)
                .filter(|e| e.path().join("result.json").exists())
                .count()
        })
        .unwrap_or(0)
}

fn submit(cluster: &Cluster, sweep: &Path, out: &Path) -> String {
    let (ok, text) = output(
        slam()
            .env("SLURM_CONF", &cluster.conf)
            .arg("sweep")
            .arg(sweep)
            .arg("--out")
            .arg(out)
            .args([
                "--slurm", "--shards", "4", "--time", "00:05:00", "--mem", "400M",
            ]),
    );
    assert!(ok, "slam sweep --slurm: {text}");
    assert!(text.contains("submitted job array"), "{text}");
    text.lines().next().unwrap().trim().to_owned()
}

#[test]
fn a_sweep_as_a_slurm_job_array_matches_the_local_run_and_resubmitting_finishes_it() {
    let needed = ["slurmctld", "slurmd", "sbatch", "squeue", "munged"];
    let missing: Vec<&str> = needed.iter().copied().filter(|c| !have(c)).collect();
    if !missing.is_empty() {
        assert!(
            std::env::var_os("CI").is_none(),
            "CI: Slurm is not installed (missing {missing:?}); .ci/run installs slurmctld, slurmd, slurm-client and munge"
        );
        eprintln!(
            "SKIPPED: Slurm is not installed (missing {missing:?}); install Debian's slurmctld slurmd slurm-client munge to run this test"
        );
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let sweep = sweep_file(
        tmp.path(),
        "slurm-sweep",
        &[
            ("tinyslam.toml", "tinySLAM", ""),
            ("odometry.toml", "odometry", ""),
        ],
        50,
    );
    // The same sweep locally, in one process.
    let local = tmp.path().join("local");
    local_sweep(&sweep, &local);

    let cluster = Cluster::start(&tmp.path().join("cluster"));

    // The array: 4 tasks of 2 runs each, on a shared output directory.
    let out = tmp.path().join("array");
    let job = submit(&cluster, &sweep, &out);
    cluster.wait(&job);
    assert_eq!(stored(&out), 8, "every run stored by the array");
    let merged = tmp.path().join("merged");
    let (ok, text) = output(slam().arg("report").arg(&out).arg("--out").arg(&merged));
    assert!(ok && text.contains("8 done"), "{text}");
    assert_eq!(
        csv_without_resources(&merged),
        csv_without_resources(&local),
        "array report = local report"
    );
    let script = std::fs::read_dir(out.join("slurm"))
        .unwrap()
        .filter_map(Result::ok)
        .find(|e| e.path().extension().is_some_and(|x| x == "sbatch"))
        .map(|e| std::fs::read_to_string(e.path()).unwrap())
        .expect("batch script kept");
    assert!(
        script.contains("#SBATCH --array=1-4")
            && script.contains("--shard \"$SLURM_ARRAY_TASK_ID/4\""),
        "{script}"
    );

    // A second array, one of whose tasks is cancelled while it runs: one GMapping run of
    // 60 particles over a whole simulated world per task, 3–6 s, so that the task is still
    // running when scancel reaches it (tinySLAM over 400 scans took 0.7 s, and the task had
    // sometimes finished by then).
    let slow = sweep_file(
        tmp.path(),
        "slurm-slow",
        &[("gmapping.toml", "GMapping", "[\"map_store.particles=60\"]")],
        1200,
    );
    let slow_local = tmp.path().join("slow-local");
    local_sweep(&slow, &slow_local);
    let out = tmp.path().join("killed");
    let job = submit(&cluster, &slow, &out);
    let t0 = Instant::now();
    let victim = loop {
        if let Some((id, _)) = cluster
            .queued(&job)
            .into_iter()
            .find(|(_, state)| state == "RUNNING")
        {
            break id;
        }
        assert!(t0.elapsed() < Duration::from_secs(60), "no task started");
        std::thread::sleep(Duration::from_millis(50));
    };
    let (ok, text) = output(cluster.cmd("scancel").arg(&victim));
    assert!(ok, "scancel {victim}: {text}");
    cluster.wait(&job);
    let after_kill = stored(&out);
    assert!(
        after_kill < 4,
        "the cancelled task left runs undone ({after_kill} stored)"
    );
    // A partial report while runs are missing.
    let (ok, text) = output(slam().arg("report").arg(&out));
    assert!(ok && text.contains(&format!("{after_kill} done")), "{text}");
    // Resubmitting runs only what is missing.
    let job = submit(&cluster, &slow, &out);
    cluster.wait(&job);
    assert_eq!(stored(&out), 4, "resubmission finished the sweep");
    let (ok, text) = output(slam().arg("report").arg(&out));
    assert!(ok && text.contains("4 done"), "{text}");
    assert_eq!(
        csv_without_resources(&out),
        csv_without_resources(&slow_local),
        "nothing lost or duplicated"
    );
    let logs: String = std::fs::read_dir(out.join("slurm"))
        .unwrap()
        .filter_map(Result::ok)
        .filter(|e| e.path().extension().is_some_and(|x| x == "out"))
        .map(|e| std::fs::read_to_string(e.path()).unwrap_or_default())
        .collect();
    assert!(logs.contains("already finished"), "task logs: {logs}");
    drop(cluster);
}
