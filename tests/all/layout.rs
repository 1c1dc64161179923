//! The command line stays thin (issue 17, item 3): main.rs only parses, dispatches and maps
//! exit codes, and no function of the command line (src/main.rs, src/cli.rs, src/cmd/) is over
//! 80 lines, as `tools/fn-lengths.py` measures them (docs/code-layout.md).

use std::path::Path;
use std::process::Command;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// `tools/fn-lengths.py ARGS` from the repository's root: (exit code, standard output).
fn fn_lengths(args: &[&str]) -> (i32, String) {
    let o = Command::new("python3")
        .arg(root().join("tools/fn-lengths.py"))
        .args(args)
        .current_dir(root())
        .output()
        .expect("python3 runs tools/fn-lengths.py");
    assert!(
        o.stderr.is_empty(),
        "fn-lengths.py: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stdout).into_owned(),
    )
}

/// The measure itself: a function's lines from `fn` to its closing brace; braces in strings,
/// characters and comments not counted; test code left out; a trait's declaration no function.
#[test]
fn fn_lengths_counts_a_function_from_fn_to_its_brace_and_leaves_tests_out() {
    let dir = std::env::temp_dir().join(format!("sans-fn-lengths-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("sample.rs");
    let body: String = (0..85).map(|i| format!("    let _x{i} = {i};\n")).collect();
    let text = format!(
        "trait T {{\n    fn declared(&self) -> u8;\n}}\n\
         /// Doc lines are not counted.\n\
         fn long() {{\n{body}    let _s = \"}}}}{{\"; let _c = '}}'; // }}\n}}\n\
         fn short<'a>(x: &'a str) -> &'a str {{\n    x\n}}\n\
         #[cfg(test)]\nmod tests {{\n    fn helper() {{\n{body}    }}\n}}\n\
         #[test]\nfn a_test() {{\n{body}}}\n"
    );
    std::fs::write(&file, text).unwrap();
    let path = file.to_str().unwrap();
    let (code, out) = fn_lengths(&[path]);
    assert_eq!(code, 0, "{out}");
    let rows: Vec<(usize, String)> = out
        .lines()
        .map(|l| {
            let mut w = l.split_whitespace();
            let n = w.next().unwrap().parse().unwrap();
            (n, w.nth(1).unwrap().to_string())
        })
        .collect();
    // `fn long() {`, 85 lines, the line with the braces in a string, a char and a comment, `}`.
    assert_eq!(
        rows,
        vec![(88, "long".to_string()), (3, "short".to_string())],
        "{out}"
    );
    let (code, out) = fn_lengths(&["--over", "80", path]);
    assert_eq!((code, out.lines().count()), (1, 1), "{out}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_command_line_has_no_function_over_80_lines_and_main_is_under_100() {
    let (code, out) = fn_lengths(&["--over", "80", "src/main.rs", "src/cli.rs", "src/cmd"]);
    assert_eq!(code, 0, "functions over 80 lines:\n{out}");
    let main = std::fs::read_to_string(root().join("src/main.rs")).unwrap();
    assert!(
        main.lines().count() < 100,
        "src/main.rs has {} lines: parsing, dispatch and exit codes only, the commands in src/cmd/",
        main.lines().count()
    );
}

/// Issue 17, item 3, for the whole source: a function over 80 lines says why just above itself
/// (a `// Long:` comment among the lines between its doc comment and its `fn`), and the README's
/// layout section names it.
#[test]
fn every_function_over_80_lines_says_why_beside_it_and_the_readme_names_it() {
    let (_, out) = fn_lengths(&["--over", "80", "src"]);
    let readme = std::fs::read_to_string(root().join("README.md")).unwrap();
    let mut unexplained = Vec::new();
    for row in out.lines() {
        // "  154 src/estimator/complementary.rs:284 propagate_to"
        let mut w = row.split_whitespace();
        let (lines, place, name) = (w.next().unwrap(), w.next().unwrap(), w.next().unwrap());
        let (path, at) = place.rsplit_once(':').unwrap();
        let at: usize = at.parse().unwrap();
        let text = std::fs::read_to_string(root().join(path)).unwrap();
        let above: Vec<&str> = text.lines().take(at - 1).collect();
        let explained = above
            .iter()
            .rev()
            .take_while(|l| {
                let l = l.trim_start();
                l.starts_with("//") && !l.starts_with("///") || l.starts_with("#[")
            })
            .any(|l| l.trim_start().starts_with("// Long"));
        if !explained || !readme.contains(&format!("{name}` (")) {
            unexplained.push(format!("{lines} {place} {name}"));
        }
    }
    assert!(
        unexplained.is_empty(),
        "over 80 lines without a `// Long:` reason above the fn or the README's mention:\n{}",
        unexplained.join("\n")
    );
}
