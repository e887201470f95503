//! Chained scan matchers from the command line: `slam check` of a chain's steps (and its
//! located errors), `--set` and sweep parameters addressing a step's key, `slam plugins`
//! listing the new matchers and the chain.

mod common;
use common::{repo, run, run_ok, slam};

/// Cartographer with a branch-and-bound then least-squares chain; line 10 is step 1's
/// `max_iterations`.
fn chain_file(dir: &std::path::Path, max_iterations: &str) -> std::path::PathBuf {
    let p = dir.join("cartographer-chain.toml");
    std::fs::write(
        &p,
        format!(
            "extends = \"{}\"\n[scan_matcher]\nplugin = \"chain\"\n\n[[scan_matcher.steps]]\nplugin = \"branch_and_bound\"\nlinear_search_window = 0.5\n\n[[scan_matcher.steps]]\nmax_iterations = {max_iterations}\nplugin = \"least_squares\"\n",
            repo().join("pipelines/cartographer.toml").display()
        ),
    )
    .unwrap();
    p
}

#[test]
fn check_validates_and_prints_every_step() {
    let dir = tempfile::tempdir().unwrap();
    let file = chain_file(dir.path(), "7");
    let out = run_ok(slam().arg("check").arg(&file));
    assert!(out.contains("plugin = \"chain\""), "{out}");
    assert_eq!(out.matches("[[scan_matcher.steps]]").count(), 2, "{out}");
    assert!(
        out.contains("plugin = \"branch_and_bound\"")
            && out.contains("linear_search_window = 0.5")
            && out.contains("max_iterations = 7")
            // The host's keys of the table stay the chain's.
            && out.contains("range_limit = 80.0"),
        "{out}"
    );
    // --set reaches a step's key, and its errors name the override.
    let out = run_ok(
        slam()
            .arg("check")
            .arg(&file)
            .args(["--set", "scan_matcher.steps.1.max_iterations=5"]),
    );
    assert!(out.contains("max_iterations = 5"), "{out}");
    let (ok, e) = run(slam()
        .arg("check")
        .arg(&file)
        .args(["--set", "scan_matcher.steps.0.min_score=2"]));
    assert!(!ok);
    assert!(
        e.contains("--set scan_matcher.steps.0.min_score=2: [scan_matcher] steps.0.min_score: 2.0 is out of range [0.1, 0.9]"),
        "{e}"
    );
}

#[test]
fn check_names_the_file_line_and_key_of_a_bad_step() {
    let dir = tempfile::tempdir().unwrap();
    let file = chain_file(dir.path(), "0");
    let (ok, e) = run(slam().arg("check").arg(&file));
    assert!(!ok);
    let at = file.display().to_string();
    assert!(
        e.contains(&format!(
            "{at}:10:1: [scan_matcher] steps.1.max_iterations: 0 is out of range [1, 1000]"
        )),
        "{e}"
    );
    let file = chain_file(dir.path(), "\"many\"");
    let (_, e) = run(slam().arg("check").arg(&file));
    assert!(
        e.contains(&format!(
            "{at}:10:1: [scan_matcher] steps.1.max_iterations: expected integer, found string"
        )),
        "{e}"
    );
    std::fs::write(
        &file,
        std::fs::read_to_string(&file)
            .unwrap()
            .replace("max_iterations = \"many\"", "max_iteration = 3")
            .replace("\"least_squares\"", "\"least_square\""),
    )
    .unwrap();
    let (_, e) = run(slam().arg("check").arg(&file));
    assert!(
        e.contains(&format!(
            "{at}:11:10: unknown scan matcher plugin `least_square` for steps.1; available: branch_and_bound, correlative, gmapping_hill_climb, least_squares, monte_carlo, none"
        )),
        "{e}"
    );
    std::fs::write(
        &file,
        std::fs::read_to_string(&file)
            .unwrap()
            .replace("\"least_square\"", "\"least_squares\""),
    )
    .unwrap();
    let (_, e) = run(slam().arg("check").arg(&file));
    assert!(
        e.contains(&format!(
            "{at}:10:1: unknown key `steps.1.max_iteration` for scan matcher plugin `least_squares` (step 1 of the chain); valid keys: plugin, library, min_range"
        )),
        "{e}"
    );
}

#[test]
fn plugins_lists_the_new_matchers_and_what_the_chain_takes() {
    let out = run_ok(slam().arg("plugins"));
    let section: String = out
        .lines()
        .skip_while(|l| !l.starts_with("[scan_matcher]"))
        .take_while(|l| !l.starts_with("[cell_model]"))
        .collect::<Vec<_>>()
        .join("\n");
    for name in ["branch_and_bound", "correlative", "chain"] {
        assert!(section.contains(&format!("  {name} ")), "{section}");
    }
    assert!(
        section.contains("steps.N.plugin") && section.contains("steps.N.KEY"),
        "{section}"
    );
    assert!(
        section.contains("linear_search_window = 7.0") && section.contains("min_score = 0.55"),
        "{section}"
    );
}

/// A sweep parameter `scan_matcher.steps.1.max_iterations` applies to the chain (whose step 1
/// declares it) and not to Cartographer's own matcher.
#[test]
fn a_sweep_parameter_addresses_a_steps_key() {
    let dir = tempfile::tempdir().unwrap();
    chain_file(dir.path(), "7");
    let sweep = dir.path().join("steps.toml");
    let text = format!(
        "seeds = [1]\n\
         [[pipeline]]\nfile = \"cartographer-chain.toml\"\nlabel = \"chain\"\n\
         [[pipeline]]\nfile = \"{}\"\nlabel = \"cartographer\"\n\
         [[dataset]]\ninput = \"sim:office\"\nmax_scans = 20\n\
         [params]\n\"scan_matcher.steps.1.max_iterations\" = [5, 10]\n",
        repo().join("pipelines/cartographer.toml").display()
    );
    std::fs::write(&sweep, &text).unwrap();
    let out = run_ok(slam().arg("sweep").arg(&sweep).arg("--list"));
    let rows: Vec<&str> = out.lines().filter(|l| l.contains("\tchain\t")).collect();
    assert_eq!(rows.len(), 2, "{out}");
    assert!(
        rows[0].contains("scan_matcher.steps.1.max_iterations=5")
            && rows[1].contains("scan_matcher.steps.1.max_iterations=10"),
        "{out}"
    );
    assert_eq!(out.matches("\tcartographer\t").count(), 1, "{out}");
    // A value out of the step's range is refused by --list, naming it.
    std::fs::write(&sweep, text.replace("[5, 10]", "[5, 0]")).unwrap();
    let (ok, e) = run(slam().arg("sweep").arg(&sweep).arg("--list"));
    assert!(!ok && e.contains("steps.1.max_iterations"), "{e}");
}
