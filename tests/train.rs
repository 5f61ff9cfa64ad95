//! `khfarm train` at the process boundary.

use crate::util::*;

// The autoencoder stage trains from a generated dataset, writes its run folder, and a second
// call resumes after the saved epoch instead of starting over.
#[test]
fn train_ae_writes_a_run_folder_and_resumes() {
    let tmp = tempfile::tempdir().unwrap();
    let (data, run, cache) = (tmp.path().join("d"), tmp.path().join("run"), tmp.path().join("c"));
    assert_success(&khfarm(&["generate", "--objects", "3", "--poses", "2", "--points", "1500", "--out", data.to_str().unwrap(), "--cache", cache.to_str().unwrap()]), "generate");
    let train = |epochs: &str| khfarm(&["train", "--data", data.to_str().unwrap(), "--out", run.to_str().unwrap(), "--stage", "ae", "--epochs", epochs, "--points", "64", "--batch", "8"]);
    assert_success(&train("2"), "train --epochs 2");
    let out = train("3");
    assert_success(&out, "train --epochs 3");
    assert!(stderr(&out).contains("ae epoch 2:") && !stderr(&out).contains("ae epoch 0:"), "{}", stderr(&out));
    let lines: Vec<serde_json::Value> = std::fs::read_to_string(run.join("metrics.jsonl")).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(lines.iter().map(|l| l["epoch"].as_u64().unwrap()).collect::<Vec<_>>(), vec![0, 1, 2]);
    assert!(lines.iter().all(|l| l["loss"].as_f64().unwrap().is_finite()));
    let config = read_json(&run.join("config.json"));
    assert_eq!(config["ae"]["points"], 64);
    assert!(run.join("ae/model.bpk").is_file());
    let bad = khfarm(&["train", "--data", tmp.path().join("missing").to_str().unwrap(), "--out", run.to_str().unwrap()]);
    assert_eq!(bad.status.code(), Some(1));
    assert!(stderr(&bad).contains("manifest.json"), "{}", stderr(&bad));
}
