//! Hostile and malformed inputs: each gives a one-line error naming the file and the element;
//! in a multi-object job the object is skipped and listed, the good objects are complete, and
//! the exit code says that some were skipped.

use std::path::Path;

use crate::util::*;

const TRIANGLE_OBJ: &str = "v 0 0 0\nv 0.3 0 0\nv 0 0.3 0\nv 0 0 0.3\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n";

/// A two-part object whose child link's mesh is `mesh` and whose joint says `joint_extra`.
fn urdf(mesh: &str, limit: &str, extra_links: &str, joint_child: &str) -> String {
    format!(
        r#"<?xml version="1.0"?>
<robot name="t">
  <link name="base"><visual><geometry><mesh filename="textured_objs/a.obj"/></geometry></visual></link>
  <link name="link_0"><visual><origin xyz="1 0 0"/><geometry><mesh filename="{mesh}"/></geometry></visual></link>
  {extra_links}
  <joint name="joint_0" type="revolute">
    <parent link="base"/><child link="{joint_child}"/><axis xyz="0 0 1"/>
    {limit}
  </joint>
</robot>
"#
    )
}

fn object(root: &Path, name: &str, urdf_text: &str) {
    let dir = root.join(name);
    std::fs::create_dir_all(dir.join("textured_objs")).unwrap();
    std::fs::write(dir.join("textured_objs/a.obj"), TRIANGLE_OBJ).unwrap();
    std::fs::write(dir.join("meta.json"), r#"{"model_cat": "Test"}"#).unwrap();
    std::fs::write(dir.join("mobility.urdf"), urdf_text).unwrap();
}

const LIMIT: &str = r#"<limit lower="-1" upper="1"/>"#;

#[test]
fn a_multi_object_job_skips_each_bad_object_with_a_one_line_reason() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("objects");
    std::fs::write(tmp.path().join("secret.obj"), TRIANGLE_OBJ).unwrap();
    let good = urdf("textured_objs/a.obj", LIMIT, "", "link_0");
    object(&root, "good_a", &good);
    object(&root, "good_b", &good);
    // (folder, URDF text, substrings the one-line reason must hold)
    let mut cases: Vec<(&str, String, Vec<&str>)> = vec![
        ("malformed_xml", good.replace("</robot>", ""), vec!["mobility.urdf:", "malformed XML"]),
        ("non_numeric_limit", urdf("textured_objs/a.obj", r#"<limit lower="0" upper="-z0.008"/>"#, "", "link_0"), vec!["mobility.urdf:8: <limit> in <joint name=\"joint_0\">", "upper=\"-z0.008\" is not a number"]),
        ("missing_mesh", urdf("textured_objs/nothere.obj", LIMIT, "", "link_0"), vec!["<link name=\"link_0\"> visual 0", "mesh file not found", "nothere.obj"]),
        ("empty_mesh", urdf("textured_objs/empty.obj", LIMIT, "", "link_0"), vec!["<link name=\"link_0\"> visual 0", "mesh file is empty"]),
        ("absolute_escape", urdf("/etc/hostname", LIMIT, "", "link_0"), vec!["<link name=\"link_0\">", "outside the input root"]),
        ("dotdot_escape", urdf("../../../secret.obj", LIMIT, "", "link_0"), vec!["<link name=\"link_0\">", "outside the input root"]),
        ("symlink_escape", urdf("textured_objs/link.obj", LIMIT, "", "link_0"), vec!["<link name=\"link_0\">", "outside the input root"]),
        ("unknown_link", urdf("textured_objs/a.obj", LIMIT, "", "ghost"), vec!["mobility.urdf:6: <joint name=\"joint_0\">", "child link 'ghost' is not defined"]),
        ("several_roots", urdf("textured_objs/a.obj", LIMIT, "<link name=\"stray\"/>", "link_0"), vec!["<robot>", "several root links (base, stray)"]),
        ("lower_above_upper", urdf("textured_objs/a.obj", r#"<limit lower="2" upper="1"/>"#, "", "link_0"), vec!["<limit> in <joint name=\"joint_0\">", "lower=2 is greater than upper=1"]),
        ("nan_origin", good.replace(r#"<origin xyz="1 0 0"/>"#, r#"<origin xyz="1 NaN 0"/>"#), vec!["<origin> in <link name=\"link_0\">", "not finite"]),
        ("entity_expansion", format!("<?xml version=\"1.0\"?>\n<!DOCTYPE r [<!ENTITY a \"aaaaaaaaaa\"><!ENTITY b \"&a;&a;&a;&a;&a;&a;&a;&a;&a;&a;\">]>\n{}", good.replace("<?xml version=\"1.0\"?>\n", "").replace("name=\"t\"", "name=\"&b;\"")), vec!["<!DOCTYPE>", "entity declarations are not allowed"]),
        ("mimic_of_nothing", good.replace(LIMIT, &format!("{LIMIT}<mimic joint=\"nope\"/>")), vec!["<joint name=\"joint_0\">", "<mimic joint=\"nope\"> names no joint"]),
        ("floating", good.replace("type=\"revolute\"", "type=\"floating\""), vec!["<joint name=\"joint_0\">", "floating joints are not supported"]),
    ];
    let cycle = r#"<?xml version="1.0"?>
<robot name="c">
  <link name="base"><visual><geometry><mesh filename="textured_objs/a.obj"/></geometry></visual></link>
  <link name="a"/><link name="b"/>
  <joint name="j1" type="fixed"><parent link="a"/><child link="b"/></joint>
  <joint name="j2" type="fixed"><parent link="b"/><child link="a"/></joint>
</robot>"#;
    cases.push(("cycle", cycle.to_string(), vec!["mobility.urdf", "cycle"]));
    let mut huge = good.clone();
    huge.push_str(&format!("<!--{}-->\n", "x".repeat(17 << 20)));
    cases.push((
        "huge_file",
        huge,
        vec!["mobility.urdf", "over the", "limit for URDF files"],
    ));
    for (name, text, _) in &cases {
        object(&root, name, text);
    }
    std::fs::write(root.join("empty_mesh/textured_objs/empty.obj"), "").unwrap();
    std::os::unix::fs::symlink(
        tmp.path().join("secret.obj"),
        root.join("symlink_escape/textured_objs/link.obj"),
    )
    .unwrap();

    let out_dir = tmp.path().join("out");
    let run = khfarm(&[
        "generate",
        "--input",
        root.to_str().unwrap(),
        "--out",
        out_dir.to_str().unwrap(),
        "--poses",
        "3",
        "--points",
        "500",
    ]);
    let err = stderr(&run);
    assert_eq!(run.status.code(), Some(3), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    let m = read_json(&out_dir.join("manifest.json"));
    let skipped = m["skipped_objects"].as_array().unwrap();
    for (name, _, needles) in &cases {
        let entry = skipped
            .iter()
            .find(|s| s["id"] == *name)
            .unwrap_or_else(|| panic!("{name} was not skipped; manifest: {m:#}"));
        let reason = entry["reason"].as_str().unwrap();
        assert!(!reason.contains('\n'), "{name}: reason is not one line: {reason}");
        assert!(
            reason.contains(&format!("{name}/mobility.urdf")),
            "{name}: reason does not name the file: {reason}"
        );
        for needle in needles {
            assert!(reason.contains(needle), "{name}: reason lacks '{needle}': {reason}");
        }
        assert!(
            err.contains(&format!("skipped {name}: ")),
            "{name} not reported on stderr"
        );
    }
    assert_eq!(skipped.len(), cases.len());
    let objects = m["objects"].as_array().unwrap();
    assert_eq!(
        objects.iter().map(|o| o["id"].as_str().unwrap()).collect::<Vec<_>>(),
        ["good_a", "good_b"]
    );
    assert!(objects.iter().all(|o| o["samples"] == 3));
    assert_eq!(
        m["totals"]["train_samples"].as_u64().unwrap() + m["totals"]["test_samples"].as_u64().unwrap(),
        6
    );
}

#[test]
fn a_single_bad_urdf_is_an_error_with_exit_code_1() {
    let tmp = tempfile::tempdir().unwrap();
    object(
        tmp.path(),
        "bad",
        &urdf(
            "textured_objs/a.obj",
            r#"<limit lower="0" upper="oops"/>"#,
            "",
            "link_0",
        ),
    );
    let run = khfarm(&[
        "generate",
        "--input",
        tmp.path().join("bad").to_str().unwrap(),
        "--out",
        tmp.path().join("o").to_str().unwrap(),
        "--poses",
        "1",
    ]);
    assert_eq!(run.status.code(), Some(1));
    let err = stderr(&run);
    assert!(
        err.contains(
            "bad/mobility.urdf:8: <limit> in <joint name=\"joint_0\">: attribute upper=\"oops\" is not a number"
        ),
        "{err}"
    );
    let run = khfarm(&["inspect", tmp.path().join("bad").to_str().unwrap()]);
    assert_eq!(run.status.code(), Some(1));
    assert_eq!(stderr(&run).lines().count(), 1, "{}", stderr(&run));
}

#[test]
fn usage_errors_exit_2() {
    assert_eq!(khfarm(&["generate", "--poses", "many"]).status.code(), Some(2));
    assert_eq!(khfarm(&["frobnicate"]).status.code(), Some(2));
}

// xarm7's meshes live in a sibling package (`../kinova_gen3/...`): refused by default, read
// once --mesh-root widens the allowed roots.
#[test]
fn mesh_root_widens_the_allowed_roots() {
    let Some(data) = shared_data() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let urdf = data.join("robots/xarm7/xarm7.urdf");
    let out = tmp.path().join("o");
    let run = khfarm(&[
        "generate",
        "--input",
        urdf.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--poses",
        "1",
        "--points",
        "500",
    ]);
    assert_eq!(run.status.code(), Some(1));
    assert!(stderr(&run).contains("outside the input root"), "{}", stderr(&run));
    let robots = data.join("robots");
    let run = khfarm(&[
        "generate",
        "--input",
        urdf.to_str().unwrap(),
        "--mesh-root",
        robots.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--poses",
        "1",
        "--points",
        "500",
    ]);
    assert_success(&run, "generate --mesh-root");
}
