//! `khfarm train` at the process boundary.

use crate::util::*;

/// Generates `objects` catalog objects, 2 poses of 1,500 points each, into `out`.
fn generate_catalog(objects: usize, out: &std::path::Path, cache: &std::path::Path) {
    assert_success(
        &khfarm(&[
            "generate",
            "--objects",
            &objects.to_string(),
            "--poses",
            "2",
            "--points",
            "1500",
            "--out",
            out.to_str().unwrap(),
            "--cache",
            cache.to_str().unwrap(),
        ]),
        "generate",
    );
}

// Long work shows progress in a log file too: with stderr a pipe (no progress bar there), each
// epoch's line arrives as its epoch ends, while training goes on, not once the stage is done.
#[test]
fn epoch_lines_reach_a_log_while_the_stage_still_trains() {
    use std::io::BufRead;
    let tmp = tempfile::tempdir().unwrap();
    let (data, run, cache) = (tmp.path().join("d"), tmp.path().join("run"), tmp.path().join("c"));
    generate_catalog(3, &data, &cache);
    let config = tmp.path().join("small.toml");
    std::fs::write(&config, "[ae.model]\npoints = 64\n[ae.train]\nbatch = 8\n").unwrap();
    let epochs = 5000;
    let mut child = std::process::Command::new(khfarm_bin())
        .args([
            "train",
            "--data",
            data.to_str().unwrap(),
            "--out",
            run.to_str().unwrap(),
        ])
        .args([
            "--stage",
            "ae",
            "--epochs",
            &epochs.to_string(),
            "--config",
            config.to_str().unwrap(),
        ])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let pipe = child.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(pipe).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(300);
    let mut seen = Vec::new();
    let first = loop {
        let left = deadline.saturating_duration_since(std::time::Instant::now());
        match rx.recv_timeout(left) {
            Ok(line) if line.contains("ae epoch 0:") => break line,
            Ok(line) => seen.push(line),
            Err(_) => {
                let _ = child.kill();
                panic!("no epoch line within 300 s; stderr so far:\n{}", seen.join("\n"));
            }
        }
    };
    // The line came while the stage had epochs left to train.
    let logged = std::fs::read_to_string(run.join("metrics.jsonl"))
        .unwrap_or_default()
        .lines()
        .count();
    let _ = child.kill();
    let _ = child.wait();
    assert!(
        logged < epochs,
        "{first}: the line came after all {logged} epochs were logged"
    );
}

// The autoencoder stage trains from a generated dataset, writes its run folder, and a second
// call resumes after the saved epoch instead of starting over.
#[test]
fn train_ae_writes_a_run_folder_and_resumes() {
    let tmp = tempfile::tempdir().unwrap();
    let (data, run, cache) = (tmp.path().join("d"), tmp.path().join("run"), tmp.path().join("c"));
    generate_catalog(3, &data, &cache);
    let config = tmp.path().join("small.toml");
    std::fs::write(&config, "[ae.model]\npoints = 64\n[ae.train]\nbatch = 8\n").unwrap();
    let train = |epochs: &str| {
        khfarm(&[
            "train",
            "--data",
            data.to_str().unwrap(),
            "--out",
            run.to_str().unwrap(),
            "--stage",
            "ae",
            "--epochs",
            epochs,
            "--config",
            config.to_str().unwrap(),
        ])
    };
    assert_success(&train("2"), "train --epochs 2");
    let out = train("3");
    assert_success(&out, "train --epochs 3");
    assert!(
        stderr(&out).contains("ae epoch 2:") && !stderr(&out).contains("ae epoch 0:"),
        "{}",
        stderr(&out)
    );
    let again = train("3");
    assert_success(&again, "train --epochs 3 again");
    assert!(
        stderr(&again).contains("already holds 3 ae epochs; nothing to do")
            && !stderr(&again).contains("training the part autoencoder"),
        "{}",
        stderr(&again)
    );
    let lines: Vec<serde_json::Value> = std::fs::read_to_string(run.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(
        lines.iter().map(|l| l["epoch"].as_u64().unwrap()).collect::<Vec<_>>(),
        vec![0, 1, 2]
    );
    assert!(lines.iter().all(|l| l["loss"].as_f64().unwrap().is_finite()));
    let config = read_json(&run.join("config.json"));
    assert_eq!(config["ae"]["model"]["points"], 64);
    assert_eq!(config["ae"]["train"]["batch"], 8);
    assert_eq!(config["ae"]["train"]["epochs"], 3);
    assert_eq!(config["backend"], "burn 0.22.1 flex (CPU)");
    assert_eq!(config["ae"]["data"][0], data.to_str().unwrap());
    assert!(run.join("ae/model.bpk").is_file());

    // Fine-tuning: another run's ae starts from this run's trained weights (at learning rate 0
    // it saves them unchanged, byte for byte: they were loaded, not initialised afresh).
    let from = |out: &std::path::Path, config: &std::path::Path| {
        khfarm(&[
            "train",
            "--data",
            data.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--stage",
            "ae",
            "--epochs",
            "1",
            "--config",
            config.to_str().unwrap(),
            "--init-from",
            run.to_str().unwrap(),
        ])
    };
    let frozen = tmp.path().join("frozen.toml");
    std::fs::write(&frozen, "[ae.model]\npoints = 64\n[ae.train]\nbatch = 8\nlr = 0.0\n").unwrap();
    let tuned = tmp.path().join("tuned");
    let out = from(&tuned, &frozen);
    assert_success(&out, "train --init-from");
    assert!(
        stderr(&out).contains(&format!(
            "ae starts from the trained weights of {}",
            run.join("ae").display()
        )),
        "{}",
        stderr(&out)
    );
    assert_eq!(
        read_json(&tuned.join("config.json"))["ae"]["init_from"],
        run.to_str().unwrap()
    );
    assert!(
        !tuned.join("ae/init.bpk").exists(),
        "the copied start goes once the stage saves"
    );
    assert!(
        std::fs::read(tuned.join("ae/model.bpk")).unwrap() == std::fs::read(run.join("ae/model.bpk")).unwrap(),
        "the started run holds the trained weights"
    );
    let other_config = tmp.path().join("other.toml");
    std::fs::write(&other_config, "[ae.model]\npoints = 32\n[ae.train]\nbatch = 8\n").unwrap();
    let out = from(&tmp.path().join("mismatch"), &other_config);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("--init-from") && stderr(&out).contains("this run asks for"),
        "{}",
        stderr(&out)
    );

    let bad = khfarm(&[
        "train",
        "--data",
        tmp.path().join("missing").to_str().unwrap(),
        "--out",
        run.to_str().unwrap(),
    ]);
    assert_eq!(bad.status.code(), Some(1));
    assert!(stderr(&bad).contains("manifest.json"), "{}", stderr(&bad));
}

// The whole learning half at the process boundary: generate a tiny set, train one short epoch
// of every stage, evaluate. The tables are printed in the paper's layouts, the JSON report and
// the dumped predictions agree (E_root recomputed here from the dump, the mAP by
// tests/oracle/seg_map.py from the dump and the shards), and --noisy on clean
// data is refused with a one-line reason.
#[test]
fn train_all_stages_then_eval_prints_the_tables() {
    let tmp = tempfile::tempdir().unwrap();
    let (data, run, cache) = (tmp.path().join("d"), tmp.path().join("run"), tmp.path().join("c"));
    generate_catalog(6, &data, &cache);
    let out = train_small(&data, &run, tmp.path(), "");
    assert_success(&out, "train --stage all");
    for stage in ["ae", "gnn", "seg", "joint"] {
        assert!(run.join(stage).join("model.bpk").is_file(), "{stage} checkpoint");
        assert!(stderr(&out).contains(&format!("{stage} epoch 0:")), "{}", stderr(&out));
        // The stage's on-disk dataset goes when the stage ends.
        let left: Vec<_> = std::fs::read_dir(run.join(stage))
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .filter(|n| n.to_string_lossy().ends_with(".tmp"))
            .collect();
        assert!(left.is_empty(), "{stage}: {left:?} left behind");
    }
    // The graph network is an ensemble of three, each member from its own seed, recorded.
    for member in ["member-1", "member-2"] {
        assert!(run.join("gnn").join(member).join("model.bpk").is_file(), "gnn {member}");
        assert!(
            stderr(&out).contains(&format!("gnn/{member} epoch 0:")),
            "{}",
            stderr(&out)
        );
    }
    assert_eq!(read_json(&run.join("config.json"))["gnn"]["train"]["members"], 3);
    let eval = |extra: &[&str]| {
        let mut args = vec!["eval", "--run", run.to_str().unwrap(), "--data", data.to_str().unwrap()];
        args.extend_from_slice(extra);
        khfarm(&args)
    };
    let (json, dump) = (tmp.path().join("eval.json"), tmp.path().join("pred.jsonl"));
    let out = eval(&[
        "--json",
        json.to_str().unwrap(),
        "--dump-predictions",
        dump.to_str().unwrap(),
    ]);
    assert_success(&out, "eval");
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    for expected in [
        "Table II layout",
        "Table I layout",
        "end to end",
        "E_root",
        "Tree F1",
        "Overall",
        "99.73",
    ] {
        assert!(text.contains(expected), "missing {expected:?} in\n{text}");
    }
    let report = read_json(&json);
    let overall = &report["gt_segmentation"]["Overall"];
    let samples = overall["samples"].as_u64().unwrap() as usize;
    assert!(samples > 0);
    let map = report["segmentation"]["Overall"]["map_50"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&map), "{map}");
    assert!(report["predicted_segmentation"]["Overall"]["tree_f1"].as_f64().unwrap() >= 0.0);
    let lines = read_jsonl(&dump);
    let gt: Vec<&serde_json::Value> = lines.iter().filter(|l| l["segmentation"] == "ground_truth").collect();
    assert_eq!(gt.len(), samples);
    let wrong_roots = gt
        .iter()
        .filter(|l| l["predicted"]["root"] != l["truth"]["root"])
        .count();
    let e_root = 100.0 * wrong_roots as f64 / samples as f64;
    assert!(
        (e_root - overall["e_root"].as_f64().unwrap()).abs() < 1e-9,
        "E_root from the dump {e_root} vs the report {}",
        overall["e_root"]
    );
    for l in &gt {
        let parents = l["predicted"]["parent"].as_array().unwrap();
        assert_eq!(
            parents.iter().filter(|p| p.is_null()).count(),
            1,
            "one root per predicted tree"
        );
    }
    // The mAP again, from the dump and the shards alone (numpy and the public MCAP readers).
    if let Some(oracle) = python_oracle(
        "tests/oracle/seg_map.py",
        &[data.to_str().unwrap(), dump.to_str().unwrap(), json.to_str().unwrap()],
    ) {
        assert_success(&oracle, "seg_map.py");
    }
    // End to end, a part's motion type weighs the graph network's probabilities and the
    // segmentation branch's, 0.3 and 0.7 by default; `--motion gnn` is the graph network's
    // argmax alone (the method). Recomputed here from the dumped probabilities; the
    // ground-truth rows do not move.
    assert_eq!(report["motion_source"], "both");
    assert_eq!(report["sleeve_rule"], true);
    let w = report["motion_seg_weight"].as_f64().unwrap();
    assert!((w - 0.7).abs() < 1e-6, "{w}");
    let predicted_lines = |lines: &[serde_json::Value]| -> Vec<serde_json::Value> {
        lines
            .iter()
            .filter(|l| l["segmentation"] == "predicted")
            .cloned()
            .collect()
    };
    let probs =
        |v: &serde_json::Value| -> Vec<f64> { v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect() };
    // The class with the largest score, or None when the top two are too close to call
    // across f32 and f64 rounding.
    let decided = |score: &[f64]| -> Option<usize> {
        let mut order: Vec<usize> = (0..score.len()).collect();
        order.sort_by(|&a, &b| score[b].total_cmp(&score[a]));
        (score[order[0]] - score[order[1]] > 1e-5).then_some(order[0])
    };
    let check_motion = |lines: &[serde_json::Value], seg_weight: f64| {
        let mut checked = 0;
        for l in predicted_lines(lines) {
            let p = &l["predicted"];
            let parts = p["parts"].as_array().unwrap();
            let sleeves: Vec<u64> = p["sleeves"]
                .as_array()
                .unwrap()
                .iter()
                .map(|k| k.as_u64().unwrap())
                .collect();
            for (k, motion) in p["motion"].as_array().unwrap().iter().enumerate() {
                if sleeves.contains(&(k as u64)) {
                    // The sleeve rule's (infer::sleeve): translating, over a rotating call.
                    assert_eq!(motion.as_u64(), Some(2), "{l}");
                    continue;
                }
                let g = probs(&p["gnn_motion_p"][k]);
                let s = probs(&parts[k]["motion_p"]);
                assert!((s.iter().sum::<f64>() - 1.0).abs() < 1e-4, "{s:?}");
                let score: Vec<f64> = (0..4).map(|c| (1.0 - seg_weight) * g[c] + seg_weight * s[c]).collect();
                if let Some(best) = decided(&score) {
                    assert_eq!(motion.as_u64(), Some(best as u64), "{l}");
                    checked += 1;
                }
            }
        }
        assert!(checked > 0, "no predicted part to check");
    };
    check_motion(&lines, w);
    let (json_gnn, dump_gnn) = (tmp.path().join("eval-gnn.json"), tmp.path().join("pred-gnn.jsonl"));
    let out = eval(&[
        "--motion",
        "gnn",
        "--json",
        json_gnn.to_str().unwrap(),
        "--dump-predictions",
        dump_gnn.to_str().unwrap(),
    ]);
    assert_success(&out, "eval --motion gnn");
    let report_gnn = read_json(&json_gnn);
    assert_eq!(report_gnn["motion_source"], "gnn");
    assert_eq!(report_gnn["gt_segmentation"], report["gt_segmentation"]);
    assert_eq!(report_gnn["segmentation"], report["segmentation"]);
    let lines_gnn = read_jsonl(&dump_gnn);
    check_motion(&lines_gnn, 0.0);
    // The default is multi-view consensus over four draws of each cloud; one draw (the path
    // before it) and three: the report says which, ground-truth rows do not move, and the
    // oracle recomputes each mAP from its own dump (the first draw's points are the ones the
    // dump names).
    assert_eq!(report["consensus_draws"], 4);
    // The run's joint head estimates the joints unless the rules are asked for; the structure
    // rows do not depend on it, and both score the same matched edges.
    assert_eq!(report["joint_estimator"], "learned head");
    let json_rules = tmp.path().join("eval-rules.json");
    let out = eval(&[
        "--gt-segmentation",
        "--joints",
        "rules",
        "--json",
        json_rules.to_str().unwrap(),
    ]);
    assert_success(&out, "eval --joints rules");
    let rules = read_json(&json_rules);
    assert_eq!(rules["joint_estimator"], "rules");
    assert_eq!(rules["gt_segmentation"], report["gt_segmentation"]);
    let edges = |r: &serde_json::Value| r["joints_gt_segmentation"]["Overall"]["edges"].as_u64().unwrap();
    assert!(edges(&rules) > 0);
    assert_eq!(edges(&rules), edges(&report));
    let (json3, dump3) = (tmp.path().join("eval3.json"), tmp.path().join("pred3.jsonl"));
    let out = eval(&[
        "--consensus",
        "3",
        "--json",
        json3.to_str().unwrap(),
        "--dump-predictions",
        dump3.to_str().unwrap(),
    ]);
    assert_success(&out, "eval --consensus 3");
    assert!(String::from_utf8_lossy(&out.stdout).contains("consensus of 3 draws"));
    let report3 = read_json(&json3);
    assert_eq!(report3["consensus_draws"], 3);
    assert_eq!(report3["gt_segmentation"], report["gt_segmentation"]);
    if let Some(oracle) = python_oracle(
        "tests/oracle/seg_map.py",
        &[data.to_str().unwrap(), dump3.to_str().unwrap(), json3.to_str().unwrap()],
    ) {
        assert_success(&oracle, "seg_map.py (consensus)");
    }
    let json1 = tmp.path().join("eval1.json");
    let out = eval(&["--consensus", "1", "--json", json1.to_str().unwrap()]);
    assert_success(&out, "eval --consensus 1");
    let report1 = read_json(&json1);
    assert_eq!(report1["consensus_draws"], 1);
    assert_eq!(report1["gt_segmentation"], report["gt_segmentation"]);
    let zero = eval(&["--consensus", "0"]);
    assert_eq!(zero.status.code(), Some(2));
    let bad = eval(&["--noisy"]);
    assert_eq!(bad.status.code(), Some(1));
    assert!(stderr(&bad).contains("holds clean samples"), "{}", stderr(&bad));
}

// A config file with a key the configuration does not have, or a value of the wrong type, is
// refused before anything is read or trained, with one line naming the file and the key, and
// exit 2 (bad input, as for a bad flag); no run folder is filled.
#[test]
fn train_config_file_errors_name_the_key_and_exit_2() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    for (text, expected) in [
        ("[seg.train]\nredraws = false\n", "unknown key `seg.train.redraws`"),
        (
            "[ae.train]\nepochs = \"many\"\n",
            "`ae.train.epochs`: invalid type: string",
        ),
        (
            "[gnn.model]\nlatent = 64\n",
            "`gnn.model.latent` is not set in a config file",
        ),
    ] {
        let file = tmp.path().join("bad.toml");
        std::fs::write(&file, text).unwrap();
        let out = khfarm(&[
            "train",
            "--data",
            tmp.path().join("no-data").to_str().unwrap(),
            "--out",
            run.to_str().unwrap(),
            "--config",
            file.to_str().unwrap(),
        ]);
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(2), "{err}");
        assert_eq!(err.lines().count(), 1, "{err}");
        assert!(err.contains(&format!("{}: {expected}", file.display())), "{err}");
        assert!(!run.join("config.json").exists());
    }
}

// The real-objects pipeline of the README ("Real objects: the corpus") in a small
// configuration on four corpus objects (two cabinets, two tables): generate with a test object
// per category, train every stage starting from a small catalog run's (the README fine-tunes
// the seg stage so), evaluate. The report names PartNet-Mobility's categories, holds exactly
// the test objects' samples, and scores them end to end.
#[test]
fn real_objects_end_to_end_on_corpus_objects() {
    let Some(shared) = shared_data() else { return };
    let corpus = shared.join("partnet-mobility-corpus");
    let tmp = tempfile::tempdir().unwrap();
    let input = tmp.path().join("objects");
    std::fs::create_dir(&input).unwrap();
    for id in ["45963", "46456", "20453", "20555"] {
        copy_dir(&corpus.join(id), &input.join(id));
    }
    let (data, run) = (tmp.path().join("d"), tmp.path().join("run"));
    assert_success(
        &khfarm(&[
            "generate",
            "--input",
            input.to_str().unwrap(),
            "--poses",
            "2",
            "--points",
            "1500",
            "--test-fraction",
            "0.5",
            "--out",
            data.to_str().unwrap(),
        ]),
        "generate",
    );
    let (catalog, catalog_run) = (tmp.path().join("catalog"), tmp.path().join("catalog-run"));
    generate_catalog(3, &catalog, &tmp.path().join("cache"));
    assert_success(
        &train_small(&catalog, &catalog_run, tmp.path(), ""),
        "train on the catalog",
    );
    let out = train_small_from(&data, &run, tmp.path(), "rotations = 4\n", Some(&catalog_run));
    assert_success(&out, "train");
    assert!(stderr(&out).contains("augmented at 4 rotations"), "{}", stderr(&out));
    for stage in ["ae", "gnn", "seg", "joint"] {
        let line = format!(
            "{stage} starts from the trained weights of {}",
            catalog_run.join(stage).display()
        );
        assert!(stderr(&out).contains(&line), "{}", stderr(&out));
    }
    assert_eq!(
        read_json(&run.join("config.json"))["seg"]["init_from"],
        catalog_run.to_str().unwrap()
    );
    let json = tmp.path().join("eval.json");
    let out = khfarm(&[
        "eval",
        "--run",
        run.to_str().unwrap(),
        "--data",
        data.to_str().unwrap(),
        "--json",
        json.to_str().unwrap(),
    ]);
    assert_success(&out, "eval");
    let report = read_json(&json);
    for table in ["gt_segmentation", "segmentation", "predicted_segmentation"] {
        let mut cats: Vec<&String> = report[table].as_object().unwrap().keys().collect();
        cats.sort();
        assert_eq!(cats, ["Overall", "StorageFurniture", "Table"], "{table}");
    }
    // One test object per category, two poses each.
    for cat in ["StorageFurniture", "Table"] {
        assert_eq!(report["gt_segmentation"][cat]["samples"], 2, "{cat}");
        let f1 = report["predicted_segmentation"][cat]["tree_f1"].as_f64().unwrap();
        assert!((0.0..=100.0).contains(&f1), "{cat}: {f1}");
    }
    let map = report["segmentation"]["Overall"]["map_50"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&map), "{map}");
}
