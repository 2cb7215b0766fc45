//! Every malformed input gets exit code 1, nothing on stdout, and one `error:` line on stderr
//! naming the file and where it is wrong (tests/corpus/EXPECTED.tsv), never a panic.

use std::path::Path;
use std::process::Command;

fn romflex(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_romflex"))
        .args(args)
        .output()
        .expect("run romflex")
}

#[test]
fn broken_mesh_corpus_gives_one_clear_line_each() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/corpus");
    let manifest = std::fs::read_to_string(dir.join("EXPECTED.tsv")).unwrap();
    let mut checked = 0;
    let mut located = 0;
    for line in manifest
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
    {
        let (file, want) = line.split_once('\t').expect("file<TAB>fragment");
        let path = dir.join(file);
        let out = romflex(&["inspect", path.to_str().unwrap()]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(
            out.status.code(),
            Some(1),
            "{file}: exit status {:?}, stderr {stderr}",
            out.status
        );
        assert!(out.stdout.is_empty(), "{file}: partial output on stdout");
        let lines: Vec<&str> = stderr.lines().collect();
        assert_eq!(lines.len(), 1, "{file}: expected one line, got {stderr}");
        assert!(lines[0].starts_with("error: "), "{file}: {stderr}");
        assert!(!stderr.contains("panicked"), "{file}: {stderr}");
        let stem = Path::new(file).file_stem().unwrap().to_str().unwrap();
        assert!(
            lines[0].contains(stem),
            "{file}: the error does not name the file: {stderr}"
        );
        assert!(
            lines[0].contains(want),
            "{file}: expected `{want}` in: {stderr}"
        );
        if ["line ", "byte ", "end of file"]
            .iter()
            .any(|k| lines[0].contains(k))
        {
            located += 1;
        }
        checked += 1;
    }
    assert!(
        checked >= 30,
        "the corpus must hold at least 30 broken files, found {checked}"
    );
    assert!(
        located >= checked - 4,
        "only {located} of {checked} errors carry a line or byte location"
    );
}

fn scene_error(body: &str) -> String {
    let dir = std::env::temp_dir().join(format!("romflex-badscene-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("scene.toml");
    std::fs::write(&path, body).unwrap();
    let out = romflex(&[
        "simulate",
        path.to_str().unwrap(),
        "--out",
        dir.join("out").to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(1), "scene should fail: {body}");
    assert!(out.stdout.is_empty());
    assert!(!dir.join("out").exists(), "a failing scene wrote output");
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(stderr.contains("scene.toml"), "{stderr}");
    stderr
}

const MESH: &str = "[mesh]\nbox = { size = [1.0, 0.1, 0.1], cells = [4, 1, 1] }\n";
const MAT: &str = "[material]\nmodel = \"linear\"\nyoungs = 1e5\npoisson = 0.3\ndensity = 1000.0\n";

#[test]
fn bad_scenes_name_the_parameter() {
    let pin = "[[pin]]\naxis = \"x\"\nbelow = 0.0\n";
    let cases = [
        (
            format!("{MESH}{}", MAT.replace("1e5", "-1.0")),
            "material.youngs",
        ),
        (
            format!("{MESH}{}", MAT.replace("0.3", "0.5")),
            "material.poisson",
        ),
        (
            format!("{MESH}{}", MAT.replace("0.3", "-1.0")),
            "material.poisson",
        ),
        (
            format!("{MESH}{}", MAT.replace("1000.0", "0.0")),
            "material.density",
        ),
        (
            format!("{MESH}{}", MAT.replace("1000.0", "nan")),
            "material.density",
        ),
        (format!("{MESH}{MAT}[solve]\ndt = -0.01\n"), "solve.dt"),
        (format!("{MESH}{MAT}[solve]\nsteps = 0\n"), "solve.steps"),
        (
            format!("{MESH}{MAT}[solve]\nkind = \"static\"\n"),
            "needs at least one [[pin]]",
        ),
        (format!("{MESH}{MAT}[solve]\ntol = 2.0\n"), "solve.tol"),
        (
            format!("{MESH}{MAT}[solve]\ndtt = 0.01\n"),
            "unknown field `dtt`",
        ),
        (
            format!("{MESH}{}", MAT.replace("linear", "rubber")),
            "unknown variant `rubber`",
        ),
        (MAT.to_string(), "missing field `mesh`"),
        (
            format!("[mesh]\nbox = {{ size = [1.0, 0.1, 0.1], cells = [0, 1, 1] }}\n{MAT}"),
            "box.cells",
        ),
        (
            format!("[mesh]\npath = \"nowhere.msh\"\n{MAT}"),
            "nowhere.msh",
        ),
        (
            format!("{MESH}{MAT}[[pin]]\naxis = \"x\"\nbelow = -5.0\n"),
            "pin[0] selects no vertex",
        ),
        (
            format!("{MESH}{MAT}{pin}[[material.region]]\nlabel = 3\nyoungs = 1e9\n"),
            "no labels",
        ),
        (
            format!(
                "{MESH}{MAT}[[material.region]]\nbox = {{ min = [0, 0, 0], max = [1, 1, 1] }}\npoisson = 0.7\n"
            ),
            "material.region[0].poisson",
        ),
        (format!("{MESH}{MAT}[output]\nevery = 0\n"), "output.every"),
        (
            format!("{MESH}{MAT}[solve]\nsteps = 3\ngravity = [0.0, 0.0]\n"),
            "line",
        ),
        (
            format!(
                "{MESH}{}{pin}[solve]\nintegrator = \"reduced\"\n[subspace]\nkind = \"skinning\"\nmodes = 4\ntransfer = \"projection\"\n",
                MAT.replace("linear", "arap")
            ),
            "subspace.transfer",
        ),
        (
            format!(
                "{MESH}{}{pin}[solve]\nintegrator = \"reduced\"\n[subspace]\nkind = \"skinning\"\nmodes = 4\ntransfer = \"splat\"\n",
                MAT.replace("linear", "arap")
            ),
            "unknown variant `splat`",
        ),
    ];
    for (body, want) in cases {
        let e = scene_error(&body);
        assert!(e.contains(want), "expected `{want}` in: {e}");
    }
}

#[test]
fn bad_per_tet_material_file_names_its_line() {
    let dir = std::env::temp_dir().join(format!("romflex-pertet-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut lines = vec!["1e5 0.3 1000"; 24];
    lines[7] = "1e5 0.6 1000";
    std::fs::write(dir.join("mat.txt"), lines.join("\n")).unwrap();
    let scene = format!("{MESH}{}per_tet = \"mat.txt\"\n", MAT);
    std::fs::write(dir.join("scene.toml"), scene).unwrap();
    let out = romflex(&[
        "simulate",
        dir.join("scene.toml").to_str().unwrap(),
        "--out",
        dir.join("o").to_str().unwrap(),
    ]);
    let e = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1));
    assert!(
        e.contains("mat.txt: line 8") && e.contains("poisson"),
        "{e}"
    );
}
