use crate::util::*;

// Forward kinematics against yourdfpy on every real object and robot, at random joint values.
#[test]
fn forward_kinematics_matches_yourdfpy_on_real_urdfs() {
    let Some(data) = shared_data() else { return };
    let mut paths: Vec<String> = std::fs::read_dir(data.join("partnet-mobility"))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| !p.to_string_lossy().contains("malformed"))
        .map(|p| p.display().to_string())
        .collect();
    paths.sort();
    for robot in [
        "robots/panda/panda.urdf",
        "robots/xarm7/xarm7.urdf",
        "robots/drones_cf2/cf2x.urdf",
    ] {
        paths.push(data.join(robot).display().to_string());
    }
    let bin = khfarm_bin().display().to_string();
    let mut args = vec![bin.as_str()];
    args.extend(paths.iter().map(String::as_str));
    args.extend(["--trials", "4", "--seed", "11"]);
    let Some(out) = python_oracle("tests/oracle/fk_yourdfpy.py", &args) else {
        return;
    };
    assert_success(&out, "fk_yourdfpy.py");
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(
        text.lines().filter(|l| l.starts_with("ok ")).count(),
        paths.len(),
        "{text}"
    );
}

// PartNet-Mobility's swivel chair: the slider+ seat is one rotating+translating part whose
// joints are the prismatic helper joint then the continuous one; 16 wheel parts rotate.
#[test]
fn inspect_json_describes_parts_of_the_swivel_chair() {
    let Some(data) = shared_data() else { return };
    let out = khfarm(&[
        "inspect",
        data.join("partnet-mobility/179").to_str().unwrap(),
        "--json",
        "--joint",
        "joint_17=0.05",
    ]);
    assert_success(&out, "inspect");
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["category"], "Chair");
    assert_eq!(v["root"], 0);
    let parts = v["parts"].as_array().unwrap();
    assert_eq!(parts.len(), 17);
    let seat: Vec<_> = parts.iter().filter(|p| p["motion"] == "rotating+translating").collect();
    assert_eq!(seat.len(), 1);
    assert_eq!(seat[0]["joints"], serde_json::json!(["joint_17", "joint_15"]));
    assert_eq!(seat[0]["parent"], 0);
    assert_eq!(parts.iter().filter(|p| p["motion"] == "rotating").count(), 15);
    assert!(v["filled_defaults"]
        .as_array()
        .unwrap()
        .iter()
        .any(|f| f.as_str().unwrap().contains("velocity")));
    // The helper moved by 0.05 m along its unit axis: its translation changed by 0.05.
    let rest = khfarm(&["inspect", data.join("partnet-mobility/179").to_str().unwrap(), "--json"]);
    let r: serde_json::Value = serde_json::from_slice(&rest.stdout).unwrap();
    let t = |m: &serde_json::Value| [0, 1, 2].map(|i| m["links"]["link_15_helper"][i][3].as_f64().unwrap());
    let (a, b) = (t(&v), t(&r));
    let moved = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
    assert!((moved - 0.05).abs() < 1e-9, "{moved}");
}

#[test]
fn inspect_rejects_unknown_joint_and_prints_a_tree() {
    let tmp = tempfile::tempdir().unwrap();
    let urdf = tmp.path().join("r.urdf");
    std::fs::write(&urdf, r#"<robot name="r"><link name="a"/><link name="b"/><joint name="j" type="revolute"><parent link="a"/><child link="b"/><limit lower="-1" upper="1"/></joint></robot>"#).unwrap();
    let out = khfarm(&["inspect", urdf.to_str().unwrap(), "--joint", "nope=1"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("no joint named 'nope'"), "{}", stderr(&out));
    let out = khfarm(&["inspect", urdf.to_str().unwrap()]);
    assert_success(&out, "inspect");
    assert!(String::from_utf8_lossy(&out.stdout).contains("part 0 [static] links: a"));
    let out = khfarm(&["inspect", urdf.to_str().unwrap(), "--joint", "j=abc"]);
    assert_eq!(out.status.code(), Some(2), "a malformed flag is a usage error");
}
