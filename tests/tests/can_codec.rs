//! The DBC codec against cantools (an independent implementation, installed by tests/run.sh):
//! random frames of every message of the bench's DBC and of a real-world DBC (GM global-A
//! powertrain, from commaai/opendbc), decoded by both.

use std::process::Command;

use io_bridge::CanFrame;
use io_bridge::dbc::Database;

fn vectors(py: &str, dbc: &std::path::Path, n: u32, seed: u32) -> serde_json::Value {
    let out = Command::new(py)
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/reference/can_vectors.py"
        ))
        .arg(dbc)
        .args([n.to_string(), seed.to_string()])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

/// Decodes every vector with our codec; returns the number of signal values compared.
fn compare(db: &Database, v: &serde_json::Value) -> usize {
    let mut compared = 0;
    for vec in v["vectors"].as_array().unwrap() {
        let id = vec["id"].as_u64().unwrap() as u32;
        let ext = vec["extended"].as_bool().unwrap();
        let hex = vec["data"].as_str().unwrap();
        let f = CanFrame::parse_compact(&format!(
            "{}#{hex}",
            if ext {
                format!("{id:08X}")
            } else {
                format!("{id:03X}")
            }
        ))
        .unwrap();
        let m = db
            .message(id, ext)
            .unwrap_or_else(|| panic!("{id:#x} missing"));
        let d = m.decode(&f).unwrap();
        let theirs = vec["signals"].as_object().unwrap();
        let ours: Vec<&str> = d.signals.iter().map(|(s, _)| s.name.as_str()).collect();
        assert_eq!(
            ours.len(),
            theirs.len(),
            "{} {hex}: we decode {ours:?}, cantools {:?}",
            m.name,
            theirs.keys().collect::<Vec<_>>()
        );
        for (name, tv) in theirs {
            let tv = tv.as_f64().unwrap();
            let ov = d
                .value(name)
                .unwrap_or_else(|| panic!("{}.{name} missing", m.name));
            assert!(
                (ov - tv).abs() <= 1e-9 * tv.abs().max(1.0),
                "{}.{name} of {hex}: ours {ov}, cantools {tv}",
                m.name
            );
            compared += 1;
        }
        // Encoding what we decoded gives the signals' bits back (values in range only: a random
        // payload can hold raw values outside the DBC's [min, max], which encode clamps).
        if d.out_of_range.is_empty() {
            let mut g = m.empty_frame();
            for (s, v) in &d.signals {
                if s.mux == io_bridge::dbc::Mux::Multiplexor {
                    m.encode(&mut g, &s.name, *v).unwrap();
                }
            }
            for (s, v) in &d.signals {
                m.encode(&mut g, &s.name, *v).unwrap();
            }
            // (Signals over 53 bits do not survive an f64 exactly; they are compared as values.)
            for (s, _) in d.signals.iter().filter(|(s, _)| s.size <= 53) {
                assert_eq!(
                    s.raw(&g.data),
                    s.raw(&f.data),
                    "{}.{} re-encoded",
                    m.name,
                    s.name
                );
            }
        }
    }
    compared
}

#[test]
fn bench_dbc_decodes_like_cantools() {
    let Some(py) = hil_tests::reference_python_with(&["cantools"]) else {
        return;
    };
    let dir = hil_tests::scratch_dir("can-codec-bench");
    let p = dir.join("bench.dbc");
    std::fs::write(&p, io_bridge::dbc::BENCH_DBC).unwrap();
    let v = vectors(&py, &p, 200, 7);
    let n = compare(&Database::bench_default(), &v);
    assert!(n > 2000, "{n} values compared");
}

#[test]
fn gm_powertrain_dbc_decodes_like_cantools_and_loads_with_a_warning() {
    let Some(py) = hil_tests::reference_python_with(&["cantools"]) else {
        return;
    };
    let p = std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/data/gm_global_a_powertrain.dbc"
    ));
    let text = std::fs::read_to_string(p).unwrap();
    let (db, warnings) = Database::parse(&text).unwrap();
    let v = vectors(&py, p, 20, 11);
    // The value table cantools refuses is the one we load with a warning.
    let dropped = v["dropped_val"].as_array().unwrap();
    assert!(!dropped.is_empty());
    for name in dropped {
        let name = name.as_str().unwrap();
        assert!(
            warnings
                .iter()
                .any(|w| w.contains(name) && w.contains("no such signal")),
            "{name}: {warnings:?}"
        );
    }
    assert!(db.messages.len() > 40);
    let n = compare(&db, &v);
    assert!(n > 1000, "{n} values compared");
}
