//! The bench's latency files read back by an independent implementation: HdrHistogram's Python
//! package (`hdrh`) decodes every interval of the `.hlog` the bench writes, and the totals and
//! percentiles match the bench's own whole-run histogram.

use std::process::Command;
use std::time::{Duration, SystemTime};

use hil_runtime::latency::{Hop, HopRecorder};

#[test]
fn hlog_files_read_back_in_hdrhistogram_python() {
    let Some(py) = hil_tests::reference_python_with(&["hdrh"]) else {
        return;
    };
    let dir = hil_tests::scratch_dir("hdr-files");
    // A skewed, wide distribution over 7.5 s of 1 ms periods: 1 µs .. 5 ms.
    let periods = 7500u64;
    let mut hop = HopRecorder::new(Hop::WakeUp, periods, 1000);
    let mut x = 12345u64;
    for k in 0..periods {
        x = x
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let u = (x >> 11) as f64 / (1u64 << 53) as f64;
        let v = (1000.0 * (5000.0f64).powf(u * u * u)) as u64;
        hop.record(k, v);
    }
    hop.write_files(&dir, SystemTime::now(), Duration::from_millis(1))
        .unwrap();
    let out = Command::new(&py)
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/reference/hdr_read.py"
        ))
        .arg(dir.join("wake_up.hlog"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let r: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let w = &r["wake_up"];
    let ours = hop.percentiles();
    assert_eq!(w["intervals"], 8, "{w}");
    assert_eq!(w["count"].as_u64().unwrap(), periods);
    // The intervals hold 2 significant digits: within 1 % of the 3-digit whole-run values.
    for (k, v) in [("p50", ours.p50), ("p99", ours.p99), ("max", ours.max)] {
        let theirs = w[k].as_f64().unwrap();
        let rel = (theirs - v as f64).abs() / v as f64;
        assert!(rel < 0.01, "{k}: hdrh {theirs} vs bench {v}");
    }
}
