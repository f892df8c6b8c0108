//! The command line, run as a user would: outputs, summaries, and clear
//! errors with exit code 2 for bad input.

use std::path::PathBuf;
use std::process::{Command, Output};

mod resources;

use raypack::accel::build::MAX_DEPTH;
use raypack::accel::traverse::single;
use raypack::accel::{BuildSettings, TlasBuilder};
use raypack::geom::{is_degenerate, Aabb};
use raypack::rayfile::{Query, RayFile};
use raypack::render::tiles::record_rays;
use raypack::render::{RayKind, RenderSettings, World};
use raypack::scene::procedural::default_scene;

fn raypack(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_raypack")).args(args).output().expect("run raypack")
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("raypack-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn text(o: &Output) -> (String, String) {
    (String::from_utf8_lossy(&o.stdout).into_owned(), String::from_utf8_lossy(&o.stderr).into_owned())
}

/// The number printed right after the first `key` in `s` (up to a space,
/// comma, parenthesis or semicolon). Panics when absent or unparsable;
/// "NaN" and "inf" parse, so callers check what they need (`finite`).
/// Runs `raypack render ARGS --out NAME.png --json NAME.json`, which must
/// succeed, and returns its stdout, the JSON breakdown and the image.
fn render_json(args: &[&str], name: &str) -> (String, serde_json::Value, image::RgbImage) {
    let (out, json) = (tmp(&format!("{name}.png")), tmp(&format!("{name}.json")));
    let mut all = vec!["render"];
    all.extend_from_slice(args);
    all.extend(["--out", out.to_str().unwrap(), "--json", json.to_str().unwrap()]);
    let o = raypack(&all);
    let (stdout, stderr) = text(&o);
    assert!(o.status.success(), "{stderr}");
    let v = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    (stdout, v, image::open(&out).unwrap().to_rgb8())
}

fn number_after(s: &str, key: &str) -> f64 {
    let (_, rest) = s.split_once(key).unwrap_or_else(|| panic!("no {key:?} in {s}"));
    let token: String = rest.trim_start().chars().take_while(|c| !" ,();".contains(*c)).collect();
    token.parse().unwrap_or_else(|e| panic!("{key:?} is followed by {token:?} ({e}) in {s}"))
}

/// A figure that is a real measurement or count: finite and > 0.
fn positive(what: &str, x: f64) -> f64 {
    assert!(x.is_finite() && x > 0.0, "{what} = {x}: not a finite positive number");
    x
}

/// `printed`, a value shown with `decimals` decimals, can be the rounding
/// of some value in `lo..=hi`.
fn rounds_from(printed: f64, decimals: i32, lo: f64, hi: f64) -> bool {
    let half = 0.5 * 10f64.powi(-decimals) * (1.0 + 1e-9);
    printed + half >= lo && printed - half <= hi
}

/// The render summary's figures, checked for sanity against each other:
/// phases add up to the frame, each kind's Mrays/s is its rays over its
/// trace time, the total is all rays over the frame, and the trace times of
/// the kinds add up to the trace phase. Returns the rays per kind.
fn check_render_summary(summary: &str, pixels: u64, lights: u64) -> [u64; 3] {
    let frame = positive("render ms", number_after(summary, "render"));
    let phases = ["trace", "shade", "generate", "other"].map(|k| number_after(summary, &format!("{k} ")));
    assert!(phases.iter().all(|p| p.is_finite() && *p >= 0.0), "{phases:?}: {summary}");
    positive("trace ms", phases[0]);
    positive("shade ms", phases[1]);
    let sum: f64 = phases.iter().sum();
    assert!((sum - frame).abs() <= 0.05 * 5.0, "phases {phases:?} add up to {sum}, not the frame {frame}: {summary}");
    let rays = ["primary", "shadow", "reflection"].map(|k| number_after(summary, &format!("{k} ")) as u64);
    let rates = ["primary", "shadow", "reflection"].map(|k| {
        let (_, rest) = summary.split_once(&format!("{k} ")).unwrap();
        number_after(rest, "(")
    });
    assert_eq!(rays[0], pixels, "one primary ray per pixel: {summary}");
    // Shadow rays: one per light per shaded hit, and shaded hits are primary
    // or reflection/refraction hits.
    assert!(rays[1] <= lights * (rays[0] + rays[2]), "{rays:?} with {lights} lights: {summary}");
    // Each kind's time from its rate, within the rate's rounding.
    let (mut lo, mut hi) = (0.0, 0.0);
    for (n, m) in rays.iter().zip(rates) {
        if *n == 0 {
            assert_eq!(m, 0.0, "no rays, no rate: {summary}");
            continue;
        }
        positive("Mrays/s", m);
        lo += *n as f64 / (m + 0.005) * 1e-3;
        hi += *n as f64 / (m - 0.005).max(1e-9) * 1e-3;
    }
    assert!(
        rounds_from(phases[0], 1, lo, hi),
        "rays / Mrays/s give {lo:.3}..{hi:.3} ms of trace, printed {}",
        phases[0]
    );
    let total = positive("total Mrays/s", number_after(summary, "total"));
    let all = rays.iter().sum::<u64>() as f64;
    let (lo, hi) = (all / (frame + 0.05) * 1e-3, all / (frame - 0.05).max(1e-9) * 1e-3);
    assert!(rounds_from(total, 2, lo, hi), "{all} rays in {frame} ms is {lo:.3}..{hi:.3} Mrays/s, printed {total}");
    rays
}

#[test]
fn render_default_scene_writes_png_and_summary() {
    let out = tmp("default.png");
    let o = raypack(&["render", "--out", out.to_str().unwrap(), "--width", "64", "--height", "40"]);
    let (stdout, stderr) = text(&o);
    assert!(o.status.success(), "{stderr}");
    let scene = default_scene();
    let head = format!(
        "default scene: {} triangles ({} unique), {} instances, load",
        scene.instanced_triangle_count(),
        scene.unique_triangle_count(),
        scene.instances.len()
    );
    assert!(stdout.starts_with(&head), "expected {head:?}: {stdout}");
    positive("load ms", number_after(&stdout, "load"));
    positive("build ms", number_after(&stdout, "build"));
    let rays = check_render_summary(&stdout, 64 * 40, scene.lights.len() as u64);
    assert!(rays[1] > 0 && rays[2] > 0, "the default scene has lights and mirrors: {stdout}");

    // The image shows the scene: not flat, and (camera 0 looks at the mirror
    // wall over the floor) the mirror's pixels are not the floor's.
    let img = image::open(&out).unwrap().to_rgb8();
    assert_eq!((img.width(), img.height()), (64, 40));
    check_image_content(&scene, &img);
}

/// The rendered default scene is an image of it: many distinct colours, and
/// the pixels whose primary ray hits the mirror material differ on average
/// from those that hit the floor (the mirror shows the scene, not the floor's
/// checker), by a margin well above 8-bit noise.
fn check_image_content(scene: &raypack::scene::Scene, img: &image::RgbImage) {
    let mut colours: Vec<[u8; 3]> = img.pixels().map(|p| p.0).collect();
    colours.sort_unstable();
    colours.dedup();
    assert!(colours.len() > 64, "only {} distinct colours: a flat image", colours.len());
    let world = World::new(scene.clone(), &BuildSettings::default());
    let cam = &scene.cameras[0];
    let material = |name: &str| scene.materials.iter().position(|m| m.name == name).unwrap_or_else(|| panic!("{name}"));
    let (mirror, floor) = (material("mirror"), material("checker floor"));
    let (w, h) = (img.width(), img.height());
    let settings = RenderSettings { width: w, height: h, ..Default::default() };
    let primary = record_rays(&world, cam, &settings, RayKind::Primary);
    // Per region: pixel count, summed colour, summed chroma (max - min channel).
    let mut counts = [0usize; 2];
    let mut sums = [[0f64; 3]; 2];
    let mut chroma = [0f64; 2];
    for (ray, &pixel) in primary.rays.iter().zip(&primary.pixels) {
        let hit = single::closest(&world.accel, ray).0;
        if !hit.is_hit() {
            continue;
        }
        let mesh = &scene.meshes[scene.instances[hit.instance as usize].mesh as usize];
        let m = mesh.triangle_materials[hit.primitive as usize] as usize;
        let Some(k) = [mirror, floor].iter().position(|&x| x == m) else { continue };
        let p = img.get_pixel(pixel % w, pixel / w).0;
        counts[k] += 1;
        for c in 0..3 {
            sums[k][c] += p[c] as f64;
        }
        chroma[k] += (*p.iter().max().unwrap() - *p.iter().min().unwrap()) as f64;
    }
    assert!(counts.iter().all(|&c| c >= 20), "mirror and floor pixels {counts:?}: the camera misses them");
    let mean = |k: usize| sums[k].map(|s| s / counts[k] as f64);
    let chroma = [0, 1].map(|k| chroma[k] / counts[k] as f64);
    eprintln!("mirror/floor: {counts:?} pixels, means {:?} {:?}, chroma {chroma:?}", mean(0), mean(1));
    assert!(
        chroma[0] > chroma[1] + 10.0,
        "mirror mean {:?} vs floor mean {:?}: the mirror shows nothing",
        mean(0),
        mean(1)
    );
}

#[test]
fn render_json_breakdown_adds_up_to_the_frame() {
    let (stdout, v, _) = render_json(&["--width", "96", "--height", "64", "--threads", "2"], "frame");
    let f = |k: &str| v[k].as_f64().unwrap_or_else(|| panic!("{k} missing: {v}"));
    let sum = f("trace_ms") + f("shade_ms") + f("generate_ms") + f("other_ms");
    assert!((sum - f("frame_ms")).abs() < 1e-6 * f("frame_ms").max(1.0), "{v}");
    assert!(f("trace_ms") > 0.0 && f("shade_ms") > 0.0 && f("generate_ms") > 0.0, "{v}");
    assert_eq!(v["rays"]["primary"].as_u64(), Some(96 * 64));
    assert!(v["rays"]["shadow"].as_u64().unwrap() > 0 && v["rays"]["reflection"].is_u64(), "{v}");
    assert_eq!(v["settings"]["width"].as_u64(), Some(96));
    assert_eq!(v["machine"]["threads"].as_u64(), Some(2));
    assert!(v["machine"]["cpu"].as_str().is_some_and(|c| !c.is_empty()) && v["machine"]["simd"].is_string());
    // The summary line prints the same split.
    assert!(stdout.contains(&format!("render {:.1} ms (trace {:.1}, shade", f("frame_ms"), f("trace_ms"))), "{stdout}");
    let rays = check_render_summary(&stdout, 96 * 64, default_scene().lights.len() as u64);
    // The kinds' trace times add up to the trace phase, and each kind's
    // printed rate is its rays over its time; the total rate is all rays
    // over the frame.
    let kinds = ["primary", "shadow", "reflection"];
    let by_kind = kinds.map(|k| v["trace_ms_by_kind"][k].as_f64().unwrap_or_else(|| panic!("{k}: {v}")));
    assert!(by_kind.iter().all(|t| t.is_finite() && *t >= 0.0), "{by_kind:?}");
    assert!((by_kind.iter().sum::<f64>() - f("trace_ms")).abs() <= 1e-9 * f("trace_ms"), "{v}");
    for (k, (n, ms)) in kinds.iter().zip(rays.iter().zip(by_kind)) {
        assert_eq!(v["rays"][k].as_u64(), Some(*n), "{k}: the summary and the JSON count the same rays");
        let (_, rest) = stdout.split_once(&format!("{k} ")).unwrap();
        let printed = number_after(rest, "(");
        let rate = if *n == 0 { 0.0 } else { *n as f64 / ms * 1e-3 };
        assert!(rounds_from(printed, 2, rate, rate), "{k}: {n} rays in {ms} ms is {rate} Mrays/s, printed {printed}");
    }
    let all = rays.iter().sum::<u64>() as f64;
    assert!((f("mrays_per_s") - all / f("frame_ms") * 1e-3).abs() <= 1e-9 * f("mrays_per_s"), "{v}");
}

#[test]
fn stats_reports_bvh() {
    let o = raypack(&["stats"]);
    let (stdout, stderr) = text(&o);
    assert!(o.status.success(), "{stderr}");
    for word in ["BLAS:", "TLAS:", "SAH cost", "nodes", "depth", "memory"] {
        assert!(stdout.contains(word), "stats lacks {word:?}: {stdout}");
    }
    // `default` names the embedded scene, as for `raypack bench`.
    let named = raypack(&["stats", "default"]);
    let (named_out, named_err) = text(&named);
    assert!(named.status.success(), "{named_err}");
    let head = |s: &str| s.lines().take(3).collect::<Vec<_>>().join("\n");
    assert_eq!(head(&named_out), head(&stdout));
    assert!(stdout.starts_with("scene: default scene (embedded)"), "{stdout}");
    check_stats_figures(&stdout, &default_scene());
    assert!(stdout.contains("(binned builder)"), "{stdout}");
    // The SBVH: its own SAH cost, and references to at least every triangle.
    let sbvh = raypack(&["stats", "--builder", "sbvh"]);
    let (sbvh_out, sbvh_err) = text(&sbvh);
    assert!(sbvh.status.success(), "{sbvh_err}");
    let blas = sbvh_out.lines().find(|l| l.starts_with("BLAS:")).expect("a BLAS line");
    assert!(blas.contains("(sbvh builder)"), "{blas}");
    positive("SBVH SAH cost", number_after(blas, "SAH cost"));
    let (refs, tris) = (number_after(blas, "mean),"), number_after(blas, "references to"));
    assert!(refs >= tris && tris == number_after(&stdout, "references to"), "{blas}");
    // The TLAS builders: the default (clustering) named, the other one
    // named with its own cost within the same bounds.
    let default_tlas = stdout.lines().find(|l| l.starts_with("TLAS:")).expect("a TLAS line");
    assert!(default_tlas.contains("(cluster builder)"), "{default_tlas}");
    let binned = raypack(&["stats", "--tlas-builder", "binned"]);
    let (binned_out, binned_err) = text(&binned);
    assert!(binned.status.success(), "{binned_err}");
    let tlas = binned_out.lines().find(|l| l.starts_with("TLAS:")).expect("a TLAS line");
    assert!(tlas.contains("(binned builder)"), "{tlas}");
    let world = World::new(default_scene(), &BuildSettings::default().with_tlas_builder(TlasBuilder::Binned));
    let boxes: Vec<Aabb> = world.accel.instances.iter().map(|i| i.world_bounds).collect();
    let (lo, hi) = sah_bounds(&boxes, 1);
    let sah = positive("binned TLAS SAH cost", number_after(tlas, "SAH cost"));
    assert!(rounds_from(sah, 2, lo, hi), "binned TLAS SAH cost {sah} outside {lo:.2}..{hi:.2}: {tlas}");
    assert_clean_error(&raypack(&["stats", "--tlas-builder", "sah"]), "cluster");
    assert_clean_error(&raypack(&["stats", "--builder", "kd"]), "binned");
    assert_clean_error(&raypack(&["stats", "--split-alpha", "2"]), "between 0 and 1");
}

/// The `stats` figures against what the scene implies. Node and leaf counts
/// of binary trees (nodes = 2 leaves - 1 per tree; the TLAS holds one
/// instance per leaf); depths at least what the leaf counts force; SAH costs
/// between a bound no tree can beat and the cost of a naive tree over the
/// same boxes (object-median splits, leaves of 16, see `median_split_cost`):
/// a binned SAH builder that loses to median splits is broken.
fn check_stats_figures(out: &str, scene: &raypack::scene::Scene) {
    let line = |p: &str| out.lines().find(|l| l.starts_with(p)).unwrap_or_else(|| panic!("no {p:?} line: {out}"));
    let (blas, tlas) = (line("BLAS:"), line("TLAS:"));
    let count = |l: &str, k: &str| {
        let x = number_after(l, k);
        assert!(x >= 0.0 && x.fract() == 0.0, "{k} {x}: {l}");
        x as usize
    };
    let (trees, nodes, leaves, depth) =
        (count(blas, "BLAS:"), count(blas, "trees,"), count(blas, "nodes,"), count(blas, "max depth"));
    let sah = positive("BLAS SAH cost", number_after(blas, "SAH cost"));
    positive("BLAS build ms", number_after(blas, "build"));
    assert_eq!(trees, scene.meshes.len(), "{blas}");
    assert_eq!(nodes + trees, 2 * leaves, "binary trees: {blas}");
    // A wide node has at most eight children and is one (but for a root),
    // and stands for at least one interior binary node.
    let wide = count(blas, "8-wide:");
    assert!(7 * wide + trees >= leaves && wide <= nodes - leaves, "wide nodes: {blas}");
    positive("BLAS collapse ms", number_after(blas, "collapse"));

    let settings = BuildSettings::default();
    let leaf = settings.max_leaf();
    let (mut weighted_lo, mut weighted_hi, mut triangles, mut min_leaves, mut min_depth) = (0.0, 0.0, 0, 0, 0);
    for mesh in &scene.meshes {
        let boxes: Vec<Aabb> = (0..mesh.triangles.len())
            .map(|i| mesh.triangle(i))
            .filter(|[a, b, c]| !is_degenerate(*a, *b, *c))
            .map(|t| Aabb::from_points(&t))
            .collect();
        let n = boxes.len();
        let (lo, hi) = sah_bounds(&boxes, leaf);
        weighted_lo += lo * n as f64;
        weighted_hi += hi * n as f64;
        triangles += n;
        let mesh_leaves = n.div_ceil(leaf);
        min_leaves += mesh_leaves;
        min_depth = min_depth.max(1 + mesh_leaves.next_power_of_two().ilog2() as usize);
    }
    assert!(leaves >= min_leaves, "{leaves} leaves cannot hold {triangles} triangles 16 at most each: {blas}");
    assert!((min_depth..=MAX_DEPTH).contains(&depth), "depth {depth}, at least {min_depth}: {blas}");
    let (lo, hi) = (weighted_lo / triangles as f64, weighted_hi / triangles as f64);
    assert!(rounds_from(sah, 2, lo, hi), "BLAS SAH cost {sah} outside {lo:.2}..{hi:.2}: {blas}");

    let world = World::new(scene.clone(), &settings);
    let traced: Vec<Aabb> =
        world.accel.tlas.instance_ids.iter().map(|&i| world.accel.instances[i as usize].world_bounds).collect();
    let n = count(tlas, "TLAS:");
    assert_eq!(n, scene.instances.len(), "every instance of the default scene is traced: {tlas}");
    let (nodes, depth) = (count(tlas, "instances,"), count(tlas, "depth"));
    assert_eq!(nodes, 2 * n - 1, "one instance per leaf: {tlas}");
    assert!((1 + n.next_power_of_two().ilog2() as usize..=n).contains(&depth), "{tlas}");
    let (lo, hi) = sah_bounds(&traced, 1);
    let sah = positive("TLAS SAH cost", number_after(tlas, "SAH cost"));
    assert!(rounds_from(sah, 2, lo, hi), "TLAS SAH cost {sah} outside {lo:.2}..{hi:.2}: {tlas}");

    let memory = line("memory:");
    let mib = positive("memory MiB", number_after(memory, "memory:"));
    let floor = ((world.accel.stats().blas_nodes + nodes) * 32 + triangles * 36) as f64 / (1 << 20) as f64;
    assert!(mib + 0.05 >= floor, "{mib} MiB cannot hold the nodes and triangles ({floor:.1} MiB): {memory}");
    positive("build ms", number_after(memory, "build"));
}

/// (Lower, upper) bound of the SAH cost (`bvh::sah_cost`, unit costs) of a
/// tree over `boxes` with leaves of at most `leaf`. Lower: the root is an
/// interior node unless everything fits one leaf (cost 1), and each leaf's
/// box contains its primitives' boxes, so the leaves cost at least the sum
/// of their areas. Upper: the naive tree's cost.
fn sah_bounds(boxes: &[Aabb], leaf: usize) -> (f64, f64) {
    let root = boxes.iter().fold(Aabb::EMPTY, |a, b| a.union(b));
    let area = root.half_area() as f64;
    let leaves: f64 = boxes.iter().map(|b| b.half_area() as f64).sum::<f64>() / area;
    let lower = if boxes.len() <= leaf { (boxes.len() as f64).min(1.0 + leaves) } else { 1.0 + leaves };
    // Grown instance boxes and f32 areas: a little slack below.
    (lower * (1.0 - 1e-4), median_split_cost(&mut boxes.to_vec(), leaf) / area)
}

/// The SAH sum (unnormalised) of the tree that splits at the object median
/// along the longest axis of the centroids until leaves hold `leaf`.
fn median_split_cost(boxes: &mut [Aabb], leaf: usize) -> f64 {
    let bounds = boxes.iter().fold(Aabb::EMPTY, |a, b| a.union(b));
    let area = bounds.half_area() as f64;
    if boxes.len() <= leaf {
        return boxes.len() as f64 * area;
    }
    let centroids = boxes.iter().fold(Aabb::EMPTY, |mut a, b| {
        a.grow(b.center());
        a
    });
    let axis = centroids.diagonal().max_position();
    boxes.sort_by(|a, b| a.center()[axis].total_cmp(&b.center()[axis]));
    let (left, right) = boxes.split_at_mut(boxes.len() / 2);
    area + median_split_cost(left, leaf) + median_split_cost(right, leaf)
}

fn assert_clean_error(o: &Output, needle: &str) {
    let (_, stderr) = text(o);
    assert_eq!(o.status.code(), Some(2), "stderr: {stderr}");
    assert!(stderr.contains(needle), "error should mention {needle:?}: {stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
}

#[test]
fn bad_input_is_a_clear_error_with_exit_code_2() {
    let out = tmp("never.png");
    let out = out.to_str().unwrap();
    assert_clean_error(&raypack(&["render", "/nonexistent/scene.gltf", "--out", out]), "scene.gltf");

    let empty = tmp("empty.glb");
    std::fs::write(&empty, b"").unwrap();
    assert_clean_error(&raypack(&["render", empty.to_str().unwrap(), "--out", out]), "empty.glb");

    let junk = tmp("junk.gltf");
    std::fs::write(&junk, b"{ this is not json").unwrap();
    assert_clean_error(&raypack(&["stats", junk.to_str().unwrap()]), "junk.gltf");

    assert_clean_error(&raypack(&["render", "--out", out, "--camera", "nope"]), "no camera");
    assert_clean_error(&raypack(&["render", "--out", out, "--width", "0"]), "image size");
    assert_clean_error(&raypack(&["render", "--out", out, "--eye", "1,2"]), "x,y,z");
    assert_clean_error(
        &raypack(&["render", "--out", "/nonexistent-dir/x.png", "--width", "8", "--height", "8"]),
        "x.png",
    );

    let rays = tmp("bad.rays");
    std::fs::write(&rays, b"RPKRAYS1 short").unwrap();
    let hits = tmp("bad.hits");
    assert_clean_error(
        &raypack(&["raycast", "--rays", rays.to_str().unwrap(), "--hits", hits.to_str().unwrap()]),
        "bad.rays",
    );
}

#[test]
fn raycast_round_trip_matches_the_library() {
    let rays = tmp("primary.rays");
    let hits = tmp("primary.hits");
    let o = raypack(&[
        "raycast",
        "--write-rays",
        rays.to_str().unwrap(),
        "--kind",
        "primary",
        "--width",
        "48",
        "--height",
        "32",
    ]);
    assert!(o.status.success(), "{}", text(&o).1);
    let file = RayFile::read(&rays).unwrap();
    assert_eq!(file.rays.len(), 48 * 32);
    assert_eq!(file.query, Query::Closest);
    let mut pixels = file.pixels.clone();
    pixels.sort();
    assert_eq!(pixels, (0..48 * 32).collect::<Vec<u32>>(), "one primary ray per pixel");

    let o = raypack(&["raycast", "--rays", rays.to_str().unwrap(), "--hits", hits.to_str().unwrap(), "--reps", "2"]);
    let (stdout, stderr) = text(&o);
    assert!(o.status.success(), "{stderr}");
    let bytes = std::fs::read(&hits).unwrap();
    assert_eq!(bytes.len(), file.rays.len() * 12);
    let world = World::new(default_scene(), &BuildSettings::default());
    let expected_hits = file.rays.iter().filter(|r| single::closest(&world.accel, r).0.is_hit()).count();
    check_raycast_line(&stdout, file.rays.len(), "hits", expected_hits);
    for (i, ray) in file.rays.iter().enumerate() {
        let expect = single::closest(&world.accel, ray).0;
        let rec = &bytes[i * 12..i * 12 + 12];
        let t = f32::from_le_bytes(rec[0..4].try_into().unwrap());
        let inst = u32::from_le_bytes(rec[4..8].try_into().unwrap());
        let prim = u32::from_le_bytes(rec[8..12].try_into().unwrap());
        assert_eq!((t.to_bits(), inst, prim), (expect.t.to_bits(), expect.instance, expect.primitive), "ray {i}");
    }

    let shadow = tmp("shadow.rays");
    let occ = tmp("shadow.hits");
    let o = raypack(&[
        "raycast",
        "--write-rays",
        shadow.to_str().unwrap(),
        "--kind",
        "shadow",
        "--width",
        "32",
        "--height",
        "24",
    ]);
    assert!(o.status.success());
    let file = RayFile::read(&shadow).unwrap();
    assert_eq!(file.query, Query::Occluded);
    assert!(!file.rays.is_empty());
    let o = raypack(&["raycast", "--rays", shadow.to_str().unwrap(), "--hits", occ.to_str().unwrap(), "--reps", "1"]);
    assert!(o.status.success());
    let occluded = file.rays.iter().filter(|r| single::occluded(&world.accel, r).0).count();
    check_raycast_line(&text(&o).0, file.rays.len(), "occluded", occluded);
    let bytes = std::fs::read(&occ).unwrap();
    assert_eq!(bytes.len(), file.rays.len());
    for (i, ray) in file.rays.iter().enumerate() {
        assert_eq!(bytes[i] == 1, single::occluded(&world.accel, ray).0, "shadow ray {i}");
    }
}

/// `raycast`'s line "N rays, H hits, mode M, T threads: median X ms over P
/// passes, R Mrays/s": the counts are the file's and the library's, the time
/// is positive and the rate is N / X within the printed rounding.
fn check_raycast_line(out: &str, rays: usize, what: &str, expected: usize) {
    assert_eq!(number_after(out, "") as usize, rays, "{out}");
    let answered = number_after(out, "rays,") as usize;
    assert!(out.contains(&format!("{answered} {what}")) && answered <= rays, "{out}");
    assert_eq!(answered, expected, "the CLI's count of {what} is the library's: {out}");
    let median = positive("median ms", number_after(out, "median"));
    let rate = positive("Mrays/s", number_after(out, "passes,"));
    let (lo, hi) = (rays as f64 / (median + 0.005) * 1e-3, rays as f64 / (median - 0.005).max(1e-9) * 1e-3);
    assert!(rounds_from(rate, 2, lo, hi), "{rays} rays in {median} ms is {lo:.2}..{hi:.2} Mrays/s: {out}");
}

#[test]
fn raycast_writes_diffuse_rays_one_per_primary_hit() {
    let (primary, diffuse) = (tmp("geo_primary.rays"), tmp("geo_diffuse.rays"));
    for (kind, out) in [("primary", &primary), ("diffuse", &diffuse)] {
        let o = raypack(&[
            "raycast",
            "--geometry-only",
            "--write-rays",
            out.to_str().unwrap(),
            "--kind",
            kind,
            "--width",
            "40",
            "--height",
            "30",
        ]);
        assert!(o.status.success(), "{}", text(&o).1);
    }
    let (p, d) = (RayFile::read(&primary).unwrap(), RayFile::read(&diffuse).unwrap());
    assert_eq!(d.query, Query::Closest);
    let world = World::new(default_scene(), &BuildSettings::default());
    let hit_pixels: Vec<u32> = p
        .rays
        .iter()
        .zip(&p.pixels)
        .filter(|(r, _)| single::closest(&world.accel, r).0.is_hit())
        .map(|(_, &px)| px)
        .collect();
    assert!(!hit_pixels.is_empty() && hit_pixels.len() < p.rays.len());
    assert_eq!(d.pixels, hit_pixels, "one diffuse ray per primary hit, in the primary rays' order");
    assert!(d.rays.iter().all(|r| r.is_valid() && (r.dir.length() - 1.0).abs() < 1e-5));
    // Fixed seed: the same file twice.
    let again = tmp("geo_diffuse2.rays");
    let o = raypack(&[
        "raycast",
        "--geometry-only",
        "--write-rays",
        again.to_str().unwrap(),
        "--kind",
        "diffuse",
        "--width",
        "40",
        "--height",
        "30",
    ]);
    assert!(o.status.success());
    assert_eq!(std::fs::read(&again).unwrap(), std::fs::read(&diffuse).unwrap());
}

#[test]
fn bench_takes_a_camera_a_light_and_the_diffuse_kind() {
    let json = tmp("bench.json");
    let o = raypack(&[
        "bench",
        "--width",
        "48",
        "--height",
        "32",
        "--passes",
        "1",
        "--threads",
        "1",
        "--modes",
        "single,auto",
        "--kinds",
        "shadow,diffuse",
        "--eye",
        "0,3,9",
        "--target",
        "0,1,0",
        "--fov",
        "60",
        "--light",
        "0,4,0",
        "--geometry-only",
        "--json",
        json.to_str().unwrap(),
    ]);
    let (stdout, stderr) = text(&o);
    assert!(o.status.success(), "{stderr}");
    assert!(stdout.contains("camera eye \"command line\"") && stdout.contains("geometry only"), "{stdout}");
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let ms = report["measurements"].as_array().unwrap();
    let kinds: Vec<&str> = ms.iter().map(|m| m["kind"].as_str().unwrap()).collect();
    assert!(kinds.contains(&"diffuse") && kinds.contains(&"shadow") && !kinds.contains(&"primary"), "{kinds:?}");
    assert!(ms.iter().all(|m| m["rays"].as_u64().unwrap() > 0 && m["mrays_per_s"].as_f64().unwrap() > 0.0));
    assert!(report["machine"]["cpu"].is_string() && report["machine"]["simd"].is_string());
    // `single`'s work per ray, per kind (and builder): every ray enters the root, and some reach triangles.
    let work = report["work"].as_array().unwrap();
    let kinds: Vec<&str> = work.iter().map(|w| w["kind"].as_str().unwrap()).collect();
    assert!(kinds.contains(&"shadow") && kinds.contains(&"diffuse") && kinds.len().is_multiple_of(2), "{work:?}");
    for w in work {
        assert!(w["nodes_per_ray"].as_f64().unwrap() >= 1.0 && w["triangles_per_ray"].as_f64().unwrap() > 0.0, "{w}");
    }
    assert!(stdout.contains("work per ray (single): shadow "), "{stdout}");

    // The light moves the shadow rays: one point light, one ray per lit hit at most.
    let elsewhere = raypack(&[
        "bench",
        "--width",
        "48",
        "--height",
        "32",
        "--passes",
        "1",
        "--threads",
        "1",
        "--modes",
        "single",
        "--kinds",
        "shadow,primary",
        "--eye",
        "0,3,9",
        "--target",
        "0,1,0",
        "--fov",
        "60",
        "--light",
        "0,4,0",
    ]);
    let (out, err) = text(&elsewhere);
    assert!(elsewhere.status.success(), "{err}");
    let count = |s: &str, k: &str| -> usize {
        let line = s.lines().find(|l| l.contains("camera eye")).unwrap();
        line.split(", ").find_map(|p| p.rsplit_once(&format!("{k} ")).map(|(_, n)| n.parse().unwrap())).unwrap()
    };
    assert!(count(&out, "shadow") <= count(&out, "primary"), "{out}");

    let help = text(&raypack(&["bench", "--help"])).0;
    assert!(help.contains("--features embree") || help.contains("--no-embree"), "{help}");
}

#[test]
fn render_time_poses_the_swarm_and_a_still_scene_rebuilds_nothing() {
    let render = |scene: &str, time: &str| {
        let args = [scene, "--time", time, "--width", "48", "--height", "32", "--threads", "2"];
        render_json(&args, &format!("{scene}-{time}"))
    };
    let (stdout, v, at1) = render("swarm", "1");
    let f = |v: &serde_json::Value, k: &str| v[k].as_f64().unwrap_or_else(|| panic!("{k} missing: {v}"));
    assert!(f(&v, "update_ms") > 0.0 && f(&v, "rebuild_ms") > 0.0, "{v}");
    let moved = raypack::scene::procedural::SWARM_MOVERS as u64;
    assert_eq!(v["animation"]["name"], "orbits");
    assert_eq!(v["animation"]["instances_moved"].as_u64(), Some(moved), "{v}");
    assert_eq!(v["updates"]["tlas_rebuilds"].as_u64(), Some(1), "{v}");
    assert!(stdout.contains(&format!("pose: {moved} instances moved, TLAS rebuilt")), "{stdout}");
    let (_, _, at2) = render("swarm", "2");
    assert_ne!(at1, at2, "the swarm moved between t = 1 and t = 2");
    let (_, _, again) = render("swarm", "21"); // one 20 s period later
    let differing = at1.pixels().zip(again.pixels()).filter(|(a, b)| a != b).count();
    assert!(differing < at1.len() / 3 / 20, "t = 21 is t = 1 up to rounding: {differing} pixels differ");
    // The default scene does not move: posing it rebuilds nothing.
    let (stdout, v, _) = render("default", "1.5");
    assert_eq!(v["updates"]["tlas_rebuilds"].as_u64(), Some(0), "{v}");
    assert_eq!(v["updates"]["updates"].as_u64(), Some(1), "{v}");
    assert_eq!(v["animation"]["instances_moved"].as_u64(), Some(0), "{v}");
    assert!(stdout.contains("pose: 0 instances moved, TLAS kept"), "{stdout}");
    // Without --time: no pose, no update.
    let (_, v, _) = render_json(&["--width", "16", "--height", "16"], "still");
    assert_eq!((f(&v, "update_ms"), f(&v, "rebuild_ms")), (0.0, 0.0));
    assert!(v["animation"].is_null() && v["updates"]["updates"].as_u64() == Some(0), "{v}");
}

/// A skinned scene posed at a time: its mesh deformed and its BLAS
/// refitted, in `stats` and in `render --json`.
#[test]
fn a_skinned_scene_reports_its_refits() {
    let Some(skin) = resources::scene_file("SimpleSkin/glTF/SimpleSkin.gltf") else { return };
    let o = raypack(&["stats", skin.to_str().unwrap(), "--time", "1"]);
    let (stdout, stderr) = text(&o);
    assert!(o.status.success(), "{stderr}");
    assert!(stdout.contains("deformed meshes: 1 (1 skinned, 0 with morph targets)"), "{stdout}");
    assert!(stdout.contains("TLAS refits 1, BLAS refits 1, BLAS rebuilds 0)"), "{stdout}");
    assert!(
        stdout.contains("pose: 0 instances moved, TLAS refitted, 1 meshes deformed (1 BLAS refits, 0 rebuilds)"),
        "{stdout}"
    );
    let (_, v, _) = render_json(&[skin.to_str().unwrap(), "--time", "1", "--width", "16", "--height", "16"], "skin");
    assert!(v["refit_ms"].as_f64().is_some_and(|ms| ms > 0.0), "{v}");
    assert_eq!(v["animation"]["meshes_deformed"].as_u64(), Some(1), "{v}");
    assert_eq!(v["animation"]["blas_refits"].as_u64(), Some(1), "{v}");
    assert_eq!(v["updates"]["blas_refits"].as_u64(), Some(1), "{v}");
    // bench --deform plays each animation's loop frame by frame.
    let json = tmp("skin-deform.json");
    let o = raypack(&[
        "bench",
        "--deform",
        skin.to_str().unwrap(),
        "--fps",
        "4",
        "--width",
        "24",
        "--height",
        "16",
        "--json",
        json.to_str().unwrap(),
    ]);
    let (stdout, stderr) = text(&o);
    assert!(o.status.success(), "{stderr}");
    assert!(stdout.contains("SimpleSkin.gltf \"animation 0\": 22 frames of 8 triangles"), "{stdout}");
    let rows: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(rows[0]["frames"].as_u64(), Some(22), "{rows}");
    assert_eq!(rows[0]["identical"].as_bool(), Some(true), "{rows}");
    assert!(rows[0]["max_degradation"].as_f64().is_some_and(|d| d > 1.0), "the strip bends: {rows}");
    // A scene without skins or morph targets is refused.
    let o = raypack(&["bench", "--deform", "default", "--width", "8", "--height", "8"]);
    assert!(!o.status.success() && text(&o).1.contains("no skinned or morphed meshes"), "{}", text(&o).1);
}

#[test]
fn time_and_animation_options_are_checked() {
    let out = tmp("bad-time.png");
    let o = raypack(&["render", "swarm", "--time", "1", "--animation", "dance", "--out", out.to_str().unwrap()]);
    let (_, stderr) = text(&o);
    assert!(
        !o.status.success() && stderr.contains("no animation \"dance\" in swarm (animations: 0 \"orbits\" (20.00 s))"),
        "{stderr}"
    );
    let o = raypack(&["render", "--time", "nan", "--out", out.to_str().unwrap()]);
    assert!(!o.status.success() && text(&o).1.contains("not a finite time"), "{}", text(&o).1);
    let o = raypack(&["render", "--animation", "0", "--out", out.to_str().unwrap()]);
    assert!(!o.status.success() && text(&o).1.contains("--time"), "--animation needs --time: {}", text(&o).1);
    // stats shows the animations and the update counters.
    let o = raypack(&["stats", "swarm", "--time", "0.5", "--threads", "2"]);
    let (stdout, stderr) = text(&o);
    assert!(o.status.success(), "{stderr}");
    assert!(stdout.contains("animations: 0 \"orbits\" (20.00 s)"), "{stdout}");
    assert!(
        stdout.contains(
            "updates: 1 (instances moved 4000, TLAS rebuilds 1, TLAS refits 0, BLAS refits 0, BLAS rebuilds 0)"
        ),
        "{stdout}"
    );
    // raycast --write-rays at a time: the rays of the posed swarm differ from those at rest.
    let (a, b) = (tmp("rays0.bin"), tmp("rays1.bin"));
    for (file, time) in [(&a, "0"), (&b, "3")] {
        let o = raypack(&[
            "raycast",
            "swarm",
            "--time",
            time,
            "--write-rays",
            file.to_str().unwrap(),
            "--kind",
            "shadow",
            "--width",
            "32",
            "--height",
            "24",
        ]);
        assert!(o.status.success(), "{}", text(&o).1);
    }
    assert_ne!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap(), "shadow rays start on moved surfaces");
}
