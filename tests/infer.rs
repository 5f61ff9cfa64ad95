//! `khfarm infer` at the process boundary: a cloud to a URDF that urdf-rs (through `inspect`),
//! yourdfpy (tests/oracle/urdf_yourdfpy.py) and rapier3d-urdf (`--simulate`) load.

use std::path::Path;

use crate::util::*;

fn generate(out: &Path, extra: &[&str]) {
    let mut args = vec!["generate", "--out", out.to_str().unwrap()];
    args.extend_from_slice(extra);
    assert_success(&khfarm(&args), "generate");
}

fn first_object(data: &Path) -> String {
    let manifest = read_json(&data.join("manifest.json"));
    manifest["objects"][0]["id"].as_str().unwrap().to_string()
}

/// `infer --truth-structure --simulate` on sample `OBJECT:0` of `data` into `out`; asserts
/// success, the three loaders, and returns prediction.json.
fn infer_truth(data: &Path, out: &Path) -> serde_json::Value {
    let sample = format!("{}:0", first_object(data));
    let run = khfarm(&[
        "infer",
        "--data",
        data.to_str().unwrap(),
        "--sample",
        &sample,
        "--truth-structure",
        "--simulate",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_success(&run, "infer --truth-structure --simulate");
    assert!(stderr(&run).contains("moving joints passed"), "{}", stderr(&run));
    let prediction = read_json(&out.join("prediction.json"));
    let sim = &prediction["simulation"]["joints"];
    assert!(sim.as_array().unwrap().iter().all(|j| j["passed"] == true), "{sim:#}");
    // urdf-rs, through khfarm's own URDF loader.
    let inspect = khfarm(&["inspect", "--json", out.join("object.urdf").to_str().unwrap()]);
    assert_success(&inspect, "inspect object.urdf");
    if let Some(oracle) = python_oracle("tests/oracle/urdf_yourdfpy.py", &[out.to_str().unwrap()]) {
        assert_success(&oracle, "urdf_yourdfpy.py");
    }
    let moving = prediction["prediction"]["joints"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|j| !j["estimate"].is_null())
        .count();
    rerun_sees_the_prediction(out, moving);
    prediction
}

/// `rerun mcap convert` (PyPI rerun-sdk) turns prediction.mcap into a recording in which the
/// cloud is coloured points and every moving joint a frame; skipped without the `rerun` command
/// unless KHFARM_REQUIRE_ORACLES is set (scripts/test installs it).
fn rerun_sees_the_prediction(out: &Path, moving_joints: usize) {
    let rrd = out.join("prediction.rrd");
    let convert = std::process::Command::new("rerun")
        .args([
            "mcap",
            "convert",
            out.join("prediction.mcap").to_str().unwrap(),
            "-o",
            rrd.to_str().unwrap(),
        ])
        .output();
    let Ok(convert) = convert else {
        assert!(
            std::env::var_os("KHFARM_REQUIRE_ORACLES").is_none(),
            "the rerun command (PyPI rerun-sdk) is missing"
        );
        eprintln!("SKIP: rerun (PyPI rerun-sdk) is not installed");
        return;
    };
    assert_success(&convert, "rerun mcap convert");
    let print = std::process::Command::new("rerun")
        .args(["rrd", "print", rrd.to_str().unwrap()])
        .output()
        .unwrap();
    assert_success(&print, "rerun rrd print");
    let text = String::from_utf8_lossy(&print.stdout);
    let chunk = |entity: &str| {
        text.lines()
            .find(|l| l.contains(&format!("- {entity} - data columns: [")) && !l.contains("McapChannel"))
            .map(str::to_string)
    };
    let cloud = chunk("/prediction/cloud").unwrap_or_else(|| panic!("no /prediction/cloud points in\n{text}"));
    assert!(
        cloud.contains("Points3D:positions") && cloud.contains("Points3D:colors"),
        "{cloud}"
    );
    let frames = chunk("/prediction/joint_frames").unwrap_or_else(|| panic!("no /prediction/joint_frames in\n{text}"));
    assert!(
        frames.contains("Transform3D:translation") && frames.contains(&format!("with {moving_joints} rows")),
        "{frames}"
    );
}

// The catalog's storage furniture with its true parts, tree and motion types: every joint the
// estimator gives has the true type and an axis within 5 degrees, every rotating joint's pivot
// line passes within 5 cm of the true hinge; the URDF loads in urdf-rs, yourdfpy (whose forward
// kinematics moves each child as the joint says) and rapier3d, where every joint reaches both
// limits along its axis without leaving its pivot or going into its parent.
#[test]
fn catalog_storage_furniture_to_a_urdf_that_simulates() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("d");
    generate(
        &data,
        &[
            "--objects",
            "2",
            "--categories",
            "StorageFurniture",
            "--poses",
            "1",
            "--points",
            "4000",
            "--test-fraction",
            "0",
            "--cache",
            tmp.path().join("c").to_str().unwrap(),
        ],
    );
    let prediction = infer_truth(&data, &tmp.path().join("o"));
    let truth = prediction["truth"].as_array().unwrap();
    assert!(!truth.is_empty(), "{prediction:#}");
    for j in truth {
        assert_eq!(j["type_right"], true, "{j}");
        assert!(j["axis_error_deg"].as_f64().unwrap() < 5.0, "{j}");
        if let Some(d) = j["pivot_distance_m"].as_f64() {
            assert!(d < 0.05, "{j}");
        }
    }
}

// One real PartNet-Mobility object (a cabinet with doors and drawers) from ../shared/data.
#[test]
fn a_real_cabinet_to_a_urdf_that_simulates() {
    let Some(shared) = shared_data() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("d");
    let object = shared.join("partnet-mobility/45213");
    generate(
        &data,
        &[
            "--input",
            object.to_str().unwrap(),
            "--poses",
            "1",
            "--points",
            "6000",
            "--test-fraction",
            "0",
        ],
    );
    let prediction = infer_truth(&data, &tmp.path().join("o"));
    assert!(
        prediction["prediction"]["joints"].as_array().unwrap().len() >= 2,
        "{prediction:#}"
    );
}

// The networks' path from a PLY file (what `scan` writes), and bad input: an empty cloud, a
// non-finite point, a PLY without z, a malformed --sample, a run folder without its seg stage.
#[test]
fn a_scanned_cloud_through_the_networks_and_bad_input() {
    let tmp = tempfile::tempdir().unwrap();
    let (data, run, cache) = (tmp.path().join("d"), tmp.path().join("run"), tmp.path().join("c"));
    generate(
        &data,
        &[
            "--objects",
            "6",
            "--poses",
            "2",
            "--points",
            "1500",
            "--cache",
            cache.to_str().unwrap(),
        ],
    );
    assert_success(&train_small(&data, &run, tmp.path(), ""), "train --stage all");
    // A cloud as `scan` writes it: x, y, z and labels, binary.
    let target = cache.join("procedural/seed-0/storage-00000");
    assert!(target.is_dir(), "no catalog object at {}", target.display());
    let scan_dir = tmp.path().join("scan");
    assert_success(
        &khfarm(&[
            "scan",
            target.to_str().unwrap(),
            "--out",
            scan_dir.to_str().unwrap(),
            "--views",
            "2",
            "--sensor",
            "none",
            "--renderer",
            "raycast",
            "--points",
            "2000",
        ]),
        "scan",
    );
    let out = tmp.path().join("o");
    let infer_with = |cloud: &Path, run: &Path| {
        khfarm(&[
            "infer",
            cloud.to_str().unwrap(),
            "--run",
            run.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ])
    };
    let infer_file = |cloud: &Path| infer_with(cloud, &run);
    assert_success(&infer_file(&scan_dir.join("fused.ply")), "infer fused.ply");
    let prediction = read_json(&out.join("prediction.json"));
    let parts = prediction["prediction"]["parts"].as_array().unwrap().len();
    assert!(parts >= 1);
    assert_eq!(
        prediction["prediction"]["labels"].as_array().unwrap().len(),
        prediction["points"].as_u64().unwrap() as usize
    );
    assert_eq!(
        prediction["prediction"]["joints"].as_array().unwrap().len(),
        parts - 1,
        "one joint per tree edge"
    );
    if let Some(oracle) = python_oracle("tests/oracle/urdf_yourdfpy.py", &[out.to_str().unwrap()]) {
        assert_success(&oracle, "urdf_yourdfpy.py on the networks' prediction");
    }
    // `train --stage all` trained the joint head, so it estimated the joints.
    assert_eq!(prediction["joint_estimator"], "learned head");
    // Both networks weighed the motion types, by default.
    assert_eq!(prediction["motion_source"], "both");
    // The true structure with the run's head: the joints of the stored sample, in a URDF
    // yourdfpy loads.
    let stored = read_json(&data.join("manifest.json"));
    let first = stored["objects"][0]["id"].as_str().unwrap().to_string();
    let truth_out = tmp.path().join("ot");
    let truth_run = khfarm(&[
        "infer",
        "--data",
        data.to_str().unwrap(),
        "--sample",
        &format!("{first}:0"),
        "--truth-structure",
        "--run",
        run.to_str().unwrap(),
        "--out",
        truth_out.to_str().unwrap(),
    ]);
    assert_success(&truth_run, "infer --truth-structure --run");
    let pt = read_json(&truth_out.join("prediction.json"));
    assert_eq!(pt["joint_estimator"], "learned head");
    assert_eq!(pt["motion_source"], "truth");
    // The head makes a rotating joint's type, with its probability; other types are the
    // motion's own and carry none.
    for joint in pt["prediction"]["joints"].as_array().unwrap() {
        let estimate = &joint["estimate"];
        let confidence = estimate["kind_confidence"].as_f64();
        match estimate["kind"].as_str().unwrap() {
            "revolute" | "continuous" => {
                assert!(confidence.is_some_and(|c| (0.5..=1.0).contains(&c)), "{estimate}")
            }
            _ => assert!(confidence.is_none(), "{estimate}"),
        }
    }
    if let Some(oracle) = python_oracle("tests/oracle/urdf_yourdfpy.py", &[truth_out.to_str().unwrap()]) {
        assert_success(&oracle, "urdf_yourdfpy.py on the learned head's joints");
    }
    // With multi-view consensus over three draws: still one label per point and one joint
    // per tree edge, in a URDF yourdfpy loads.
    let consensus_out = tmp.path().join("o3");
    let run3 = khfarm(&[
        "infer",
        scan_dir.join("fused.ply").to_str().unwrap(),
        "--run",
        run.to_str().unwrap(),
        "--consensus",
        "3",
        "--out",
        consensus_out.to_str().unwrap(),
    ]);
    assert_success(&run3, "infer --consensus 3");
    let p3 = read_json(&consensus_out.join("prediction.json"));
    let parts3 = p3["prediction"]["parts"].as_array().unwrap().len();
    assert!(parts3 >= 1);
    assert_eq!(
        p3["prediction"]["labels"].as_array().unwrap().len(),
        p3["points"].as_u64().unwrap() as usize
    );
    assert_eq!(p3["prediction"]["joints"].as_array().unwrap().len(), parts3 - 1);
    if let Some(oracle) = python_oracle("tests/oracle/urdf_yourdfpy.py", &[consensus_out.to_str().unwrap()]) {
        assert_success(&oracle, "urdf_yourdfpy.py on the consensus prediction");
    }

    // The scan turned so that its front faces +y (as a user's scanner may have it), then
    // turned back by `--front +y`: the same points exactly (a quarter turn only swaps and
    // negates coordinates), so the same labels as the scan as it was.
    let fused =
        khfarm::infer::cloud::read_cloud(&scan_dir.join("fused.ply"), khfarm::infer::cloud::UpAxis::ZUp).unwrap();
    let mut text = format!(
        "ply\nformat ascii 1.0\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nend_header\n",
        fused.len()
    );
    for [x, y, z] in &fused {
        text += &format!("{y} {} {z}\n", -x);
    }
    let turned = tmp.path().join("turned.ply");
    std::fs::write(&turned, text).unwrap();
    let turned_out = tmp.path().join("of");
    let front = khfarm(&[
        "infer",
        turned.to_str().unwrap(),
        "--front",
        "+y",
        "--run",
        run.to_str().unwrap(),
        "--out",
        turned_out.to_str().unwrap(),
    ]);
    assert_success(&front, "infer --front +y");
    let pf = read_json(&turned_out.join("prediction.json"));
    assert_eq!(pf["prediction"]["labels"], prediction["prediction"]["labels"]);
    assert!(
        pf["frame"].as_str().unwrap().contains("+y front faces -x"),
        "{}",
        pf["frame"]
    );
    assert_eq!(prediction["frame"], "object frame, z up, metres");

    let header = "ply\nformat ascii 1.0\nelement vertex {n}\nproperty float x\nproperty float y\n{z}end_header\n";
    let cases = [
        (
            "empty.ply",
            header.replace("{n}", "0").replace("{z}", "property float z\n"),
            "holds no point",
        ),
        (
            "nan.ply",
            header.replace("{n}", "2").replace("{z}", "property float z\n") + "0 0 0\n1 nan 0\n",
            "point 1 is not finite",
        ),
        (
            "noz.ply",
            header.replace("{n}", "1").replace("{z}", "") + "0 0\n",
            "lacks an x, y or z",
        ),
        (
            // An object in millimetres: 1.7 km across to networks trained in metres.
            "mm.ply",
            header.replace("{n}", "2").replace("{z}", "property float z\n") + "0 0 0\n1000 1000 1000\n",
            "1732.051 m across",
        ),
    ];
    // The run records the size it was trained at; infer bounds clouds by it.
    let largest_m = read_json(&run.join("config.json"))["gnn"]["largest_cloud_diagonal_m"]
        .as_f64()
        .expect("config.json records gnn.largest_cloud_diagonal_m");
    assert!(largest_m > 0.1 && largest_m < 5.0, "{largest_m}");
    for (name, text, expected) in cases {
        let path = tmp.path().join(name);
        std::fs::write(&path, text).unwrap();
        let bad = infer_file(&path);
        assert_eq!(bad.status.code(), Some(2), "{name}: {}", stderr(&bad));
        let err = stderr(&bad);
        assert!(
            err.contains(expected) && err.contains(name) && err.lines().count() == 1,
            "{name}: {err}"
        );
    }
    let bad = khfarm(&[
        "infer",
        "--data",
        data.to_str().unwrap(),
        "--sample",
        "no-pose",
        "--run",
        run.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(bad.status.code(), Some(2), "{}", stderr(&bad));
    assert!(stderr(&bad).contains("OBJECT_ID:POSE"), "{}", stderr(&bad));
    let bad = khfarm(&[
        "infer",
        "--data",
        data.to_str().unwrap(),
        "--sample",
        &format!("{first}:0"),
        "--front",
        "-y",
        "--run",
        run.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(bad.status.code(), Some(2), "{}", stderr(&bad));
    assert!(stderr(&bad).contains("--front turns a CLOUD file"), "{}", stderr(&bad));
    // A run folder from another version: a seg record whose layers are not this build's.
    let foreign = tmp.path().join("foreign");
    copy_dir(&run, &foreign);
    std::fs::copy(run.join("ae").join("model.bpk"), foreign.join("seg").join("model.bpk")).unwrap();
    let bad = infer_with(&scan_dir.join("fused.ply"), &foreign);
    assert_eq!(bad.status.code(), Some(2), "{}", stderr(&bad));
    let err = stderr(&bad);
    assert!(
        err.contains("its `seg` stage does not load in this khfarm")
            && err.contains("--stage seg")
            && err.lines().count() == 1,
        "{err}"
    );
    std::fs::remove_dir_all(run.join("seg")).unwrap();
    let bad = infer_file(&scan_dir.join("fused.ply"));
    assert_eq!(bad.status.code(), Some(1));
    assert!(stderr(&bad).contains("no trained `seg` stage"), "{}", stderr(&bad));
}
