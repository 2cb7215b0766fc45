//! A bounded mutation fuzzer for every input parser (MEDIT, Gmsh, TetGen, scenes), on stable
//! Rust. Hand-written because cargo-fuzz needs a nightly toolchain that CI machines may lack;
//! it mutates valid and broken seed files (bit flips, byte edits, splices, truncation, hostile
//! tokens) and fails if any parse or validation panics instead of returning an error.
//!
//!   cargo run --release --example fuzz_parsers -- [SECONDS_PER_TARGET] [TARGET…]
//!
//! A crashing input is saved to `fuzz-crashes/` and the process exits 1.

use romflex::mesh::io::{gmsh, medit, tetgen};
use romflex::mesh::{ValidationOptions, generate, validate};
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

const TOKENS: &[&[u8]] = &[
    b"nan",
    b"-inf",
    b"-1",
    b"0",
    b"4294967296",
    b"99999999999999999999",
    b"1e308",
    b"\n",
    b" ",
    b"$EndNodes",
    b"$Nodes",
    b"$Elements",
    b"Vertices",
    b"Tetrahedra",
    b"End",
    b"\"",
    b"[",
    b"=",
    b"\x00\x00\x00\x80",
];

fn mutate(rng: &mut Rng, seed: &[u8]) -> Vec<u8> {
    let mut d = seed.to_vec();
    for _ in 0..1 + rng.below(4) {
        let len = d.len();
        match rng.below(7) {
            0 if len > 0 => {
                let i = rng.below(len);
                d[i] ^= 1 << rng.below(8);
            }
            1 if len > 0 => {
                let i = rng.below(len);
                d[i] = b"0123456789-. \n$e"[rng.below(16)];
            }
            2 if len > 0 => {
                let (a, n) = (rng.below(len), rng.below(64));
                d.drain(a..(a + n).min(len));
            }
            3 if len > 0 => {
                let (a, n) = (rng.below(len), rng.below(64));
                let chunk = d[a..(a + n).min(len)].to_vec();
                let at = rng.below(d.len());
                d.splice(at..at, chunk);
            }
            4 => d.truncate(rng.below(len + 1)),
            _ => {
                let t = TOKENS[rng.below(TOKENS.len())];
                let at = rng.below(len + 1);
                d.splice(at..at, t.iter().copied());
            }
        }
    }
    d
}

type Target = fn(&[u8]);

fn load_checked(parsed: romflex::Result<romflex::mesh::io::LoadedMesh>) {
    if let Ok(mut l) = parsed {
        let _ = validate(&mut l.mesh, ValidationOptions { reorient: true });
    }
}

fn fuzz_medit(d: &[u8]) {
    if let Ok(s) = std::str::from_utf8(d) {
        load_checked(medit::parse(Path::new("fuzz.mesh"), s));
    }
}
fn fuzz_gmsh(d: &[u8]) {
    load_checked(gmsh::parse(Path::new("fuzz.msh"), d));
}
fn fuzz_tetgen(d: &[u8]) {
    // The first half is the .node file, the second the .ele file (split at a 0xFF byte).
    let Ok(s) = std::str::from_utf8(d) else {
        return;
    };
    let (node, ele) = s.split_once('\u{1}').unwrap_or((s, "1 4 0\n1 1 2 3 4\n"));
    load_checked(tetgen::parse(
        Path::new("f.node"),
        node,
        Path::new("f.ele"),
        ele,
    ));
}
fn fuzz_scene(d: &[u8]) {
    if let Ok(s) = std::str::from_utf8(d)
        && let Ok(scene) = romflex::scene::Scene::from_str(s, Path::new("fuzz.toml"))
    {
        // Only small generated meshes: a fuzzed cell count must not exhaust memory.
        let small = scene.spec.mesh.path.is_none()
            && scene
                .spec
                .mesh
                .box_
                .is_none_or(|b| b.cells.iter().product::<usize>() <= 64)
            && scene
                .spec
                .mesh
                .cylinder
                .is_none_or(|c| c.cells[0] * c.cells[1] <= 16);
        if small {
            let _ = romflex::scene::prepare(&scene);
        }
    }
}

fn fuzz_snapshots(d: &[u8]) {
    let _ = romflex::neural::SnapshotSet::parse(Path::new("fuzz.rfsnap"), d);
}
fn fuzz_model(d: &[u8]) {
    if let Ok(s) = std::str::from_utf8(d)
        && let Ok(field) = romflex::neural::FieldWeights::parse("fuzz.json", s)
    {
        let _ = field.evaluate(&[[0.1, 0.2, 0.3]]);
    }
}

fn seeds(target: &str) -> Vec<Vec<u8>> {
    let corpus = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/corpus");
    let mesh = generate::box_mesh([1.0, 1.0, 1.0], [2, 1, 1]).expect("box");
    let mut out: Vec<Vec<u8>> = Vec::new();
    let ext = match target {
        "medit" => {
            out.push(medit::write(&mesh, None).into_bytes());
            "mesh"
        }
        "gmsh" => {
            out.push(gmsh::write_v22_ascii(&mesh).into_bytes());
            out.push(gmsh::write_v41_ascii(&mesh).into_bytes());
            out.push(gmsh::write_v22_binary(&mesh));
            "msh"
        }
        "tetgen" => {
            let (n, e) = tetgen::write(&mesh, Some(&vec![1; mesh.num_tets()]));
            out.push(format!("{n}\u{1}{e}").into_bytes());
            "node"
        }
        "snapshots" => {
            let set = romflex::neural::SnapshotSet {
                sequences: vec![romflex::neural::Sequence {
                    name: "s".into(),
                    points: mesh.vertices.clone(),
                    times: vec![0.01, 0.02],
                    frames: vec![vec![1e-3; 3 * mesh.num_vertices()]; 2],
                }],
            };
            let file =
                std::env::temp_dir().join(format!("fuzz-seed-{}.rfsnap", std::process::id()));
            if set.save(&file).is_ok()
                && let Ok(b) = std::fs::read(&file)
            {
                out.push(b);
            }
            let _ = std::fs::remove_file(&file);
            "rfsnap"
        }
        "model" => {
            let layer = |i: usize, o: usize| romflex_training::DenseLayer {
                inputs: i,
                outputs: o,
                weight: vec![0.1; i * o],
                bias: vec![0.0; o],
            };
            let field = romflex::neural::FieldWeights {
                k: 2,
                activation: romflex_training::Activation::Siren { omega0: 30.0 },
                center: [0.0; 3],
                scale: 1.0,
                layers: vec![layer(3, 4), layer(4, 6)],
            };
            if let Ok(text) = serde_json::to_string(&field) {
                out.push(text.into_bytes());
            }
            "json"
        }
        _ => {
            let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("data");
            for e in std::fs::read_dir(&data).into_iter().flatten().flatten() {
                if e.path().extension().is_some_and(|x| x == "toml")
                    && let Ok(b) = std::fs::read(e.path())
                {
                    out.push(b);
                }
            }
            "toml"
        }
    };
    for e in std::fs::read_dir(&corpus).into_iter().flatten().flatten() {
        if e.path().extension().is_some_and(|x| x == ext)
            && let Ok(b) = std::fs::read(e.path())
        {
            out.push(b);
        }
    }
    out
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let secs: u64 = args.first().and_then(|s| s.parse().ok()).unwrap_or(10);
    let mut targets: Vec<&str> = args.iter().skip(1).map(String::as_str).collect();
    if targets.is_empty() {
        targets = vec!["medit", "gmsh", "tetgen", "scene", "snapshots", "model"];
    }
    std::panic::set_hook(Box::new(|_| {}));
    let mut failed = false;
    for name in targets {
        let run: Target = match name {
            "medit" => fuzz_medit,
            "gmsh" => fuzz_gmsh,
            "tetgen" => fuzz_tetgen,
            "scene" => fuzz_scene,
            "snapshots" => fuzz_snapshots,
            "model" => fuzz_model,
            other => {
                eprintln!(
                    "unknown target {other} (medit | gmsh | tetgen | scene | snapshots | model)"
                );
                std::process::exit(2);
            }
        };
        let seeds = seeds(name);
        let mut rng = Rng(0x9E37_79B9_7F4A_7C15);
        let deadline = Instant::now() + Duration::from_secs(secs);
        let mut execs = 0u64;
        while Instant::now() < deadline {
            let pick = rng.below(seeds.len());
            let input = mutate(&mut rng, &seeds[pick]);
            execs += 1;
            if catch_unwind(AssertUnwindSafe(|| run(&input))).is_err() {
                let dir = PathBuf::from("fuzz-crashes");
                let _ = std::fs::create_dir_all(&dir);
                let file = dir.join(format!("{name}-{execs}.bin"));
                let _ = std::fs::write(&file, &input);
                eprintln!("{name}: PANIC on input saved to {}", file.display());
                failed = true;
                break;
            }
        }
        println!(
            "{name}: {execs} inputs in {secs} s, {}",
            if failed { "FAILED" } else { "no panic" }
        );
    }
    std::process::exit(i32::from(failed));
}
