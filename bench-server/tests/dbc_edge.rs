//! The edge cases of real DBC files against cantools: a 29-bit id without the extended flag,
//! Windows-1252 text, 64-bit signals decoded and encoded exactly, and rounding half to even,
//! through `io-bridge decode --json` and `encode --json` as a user runs them.

use std::io::Write;
use std::process::{Command, Stdio};

use serde_json::{Value, json};

mod common;
use common::{exe, scratch};

/// Windows-1252 bytes: the unit is "°C" (0xB0), as Vector's tools write it.
fn edge_dbc() -> Vec<u8> {
    let text = "VERSION \"\"\n\nNS_ :\n\nBS_:\n\nBU_: ECU\n\n\
BO_ 419361024 Big29: 8 ECU\n SG_ Counter64 : 0|64@1+ (1,0) [0|18446744073709551615] \"\" ECU\n\n\
BO_ 2147484672 Signed64: 8 ECU\n SG_ S64 : 7|64@0- (1,0) [-9223372036854775808|9223372036854775807] \"\" ECU\n\n\
BO_ 300 Halves: 4 ECU\n SG_ Temp : 0|16@1- (0.5,0) [-100|100] \"\u{b0}C\" ECU\n SG_ Ratio : 16|16@1+ (0.1,0) [0|1000] \"\" ECU\n\n\
CM_ BO_ 419361024 \"a 29-bit id without the extended flag\";\n\
BA_DEF_ BO_ \"GenMsgCycleTime\" INT 0 10000;\n\
BA_ \"GenMsgCycleTime\" BO_ 419361024 100;\n";
    text.chars()
        .map(|c| if c == '\u{b0}' { 0xB0 } else { c as u8 })
        .collect()
}

fn io_bridge(args: &[&str]) -> (Value, String) {
    let out = Command::new(exe("io-bridge")).args(args).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "{args:?}: {err}");
    (serde_json::from_slice(&out.stdout).unwrap(), err)
}

/// Decodes `frames` and encodes `encodes` with `io-bridge` and with cantools; both must agree
/// exactly (the same signals present, the same values, the same bytes). Returns the stderr of
/// the first decode.
fn agree_with_cantools(
    name: &str,
    dbc_bytes: &[u8],
    encoding: &str,
    frames: &[&str],
    encodes: &[(&str, Value)],
) -> Option<String> {
    let py = common::python_with("cantools")?;
    let d = scratch(name);
    let dbc = d.join("edge.dbc");
    std::fs::write(&dbc, dbc_bytes).unwrap();
    let dbc_s = dbc.to_str().unwrap();
    let mut child = Command::new(&py)
        .arg(
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/reference/dbc_edge.py"),
        )
        .args([dbc_s, encoding])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let req = json!({"decode": frames, "encode": encodes});
    child
        .stdin
        .take()
        .unwrap()
        .write_all(req.to_string().as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success());
    let want: Value = serde_json::from_slice(&out.stdout).unwrap();
    let mut first_err = None;
    for (i, f) in frames.iter().enumerate() {
        let (got, err) = io_bridge(&["decode", "--dbc", dbc_s, "--json", "--frame", f]);
        first_err.get_or_insert(err);
        let names: Vec<&str> = got["signals"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| s["name"].as_str().unwrap())
            .collect();
        let mut want_names: Vec<&str> = want["decode"][i]
            .as_object()
            .unwrap()
            .keys()
            .map(String::as_str)
            .collect();
        let mut sorted = names.clone();
        sorted.sort();
        want_names.sort();
        assert_eq!(sorted, want_names, "{f}: the signals present");
        for s in got["signals"].as_array().unwrap() {
            let name = s["name"].as_str().unwrap();
            // Exactly: integers compare as integers (2^64 - 1 is not an f64).
            assert_eq!(s["value"], want["decode"][i][name], "{f} {name}: {got}");
        }
    }
    for (i, (m, sigs)) in encodes.iter().enumerate() {
        let args: Vec<String> = sigs
            .as_object()
            .unwrap()
            .iter()
            .map(|(k, v)| format!("{k}={v}"))
            .collect();
        let mut a = vec!["encode", "--dbc", dbc_s, "--json", "--message", m];
        a.extend(args.iter().map(String::as_str));
        let (got, _) = io_bridge(&a);
        assert_eq!(got["frame"], want["encode"][i], "{m} {sigs}");
        // Within range: nothing clamped (the maximum u64 no longer wraps to 0).
        assert_eq!(got["clamped"], json!([]), "{m} {sigs}");
    }
    Some(first_err.unwrap_or_default())
}

#[test]
fn edge_case_dbc_files_decode_and_encode_as_cantools_does() {
    let frames = [
        "18FEF100#0BB4312060F65E3A",
        "18FEF100#FFFFFFFFFFFFFFFF",
        "00000400#8000000000000001",
        "00000400#FFFFFFFFFFFFFFFE",
        "12C#FBFF0300",
    ];
    let encodes: Vec<(&str, Value)> = vec![
        ("Big29", json!({"Counter64": 18446744073709551615u64})),
        ("Big29", json!({"Counter64": 4206069994728043531u64})),
        ("Signed64", json!({"S64": 9223372036854775807i64})),
        ("Signed64", json!({"S64": -9223372036854775807i64})),
        ("Halves", json!({"Temp": 0.25, "Ratio": 0.25})),
        ("Halves", json!({"Temp": 0.75, "Ratio": 0.35})),
        ("Halves", json!({"Temp": -0.25, "Ratio": 12.25})),
        ("Halves", json!({"Temp": -1.25, "Ratio": 0.05})),
    ];
    let Some(err) = agree_with_cantools("dbc-edge", &edge_dbc(), "cp1252", &frames, &encodes)
    else {
        return;
    };
    // The file's two oddities are said, not fatal.
    assert!(err.contains("read as Windows-1252"), "{err}");
    assert!(
        err.contains("message Big29: id 0x18fef100 needs 29 bits"),
        "{err}"
    );
    let d = scratch("dbc-edge-more");
    let dbc = d.join("edge.dbc");
    std::fs::write(&dbc, edge_dbc()).unwrap();
    let (got, _) = io_bridge(&[
        "decode",
        "--dbc",
        dbc.to_str().unwrap(),
        "--json",
        "--frame",
        "12C#FBFF0300",
    ]);
    assert_eq!(got["signals"][0]["unit"], "\u{b0}C");
    // Beyond 64 bits is clamped, and says so.
    let (got, _) = io_bridge(&[
        "encode",
        "--dbc",
        dbc.to_str().unwrap(),
        "--json",
        "--message",
        "Big29",
        "Counter64=18446744073709551616",
    ]);
    assert_eq!(got["frame"], "18FEF100#FFFFFFFFFFFFFFFF");
    assert_eq!(got["clamped"], json!(["Counter64"]));
}

const EXT_MUX_AND_FLOATS: &str = "VERSION \"\"\n\nNS_ :\n\nBS_:\n\nBU_: ECU\n\n\
BO_ 500 ExtMux: 8 ECU\n SG_ Top M : 0|8@1+ (1,0) [0|255] \"\" ECU\n SG_ Mid m1M : 8|8@1+ (1,0) [0|255] \"\" ECU\n\
 SG_ LeafA m2 : 16|16@1+ (1,0) [0|65535] \"\" ECU\n SG_ LeafB m3 : 16|16@1+ (1,0) [0|65535] \"\" ECU\n\
 SG_ Other m0 : 8|16@1+ (1,0) [0|65535] \"\" ECU\n\n\
BO_ 501 Floats: 8 ECU\n SG_ F32 : 0|32@1- (1,0) [0|0] \"\" ECU\n SG_ F32b : 32|32@1- (2,1) [0|0] \"\" ECU\n\n\
BO_ 502 Double: 8 ECU\n SG_ F64 : 7|64@0- (1,0) [0|0] \"\" ECU\n\n\
SG_MUL_VAL_ 500 Mid Top 1-1;\nSG_MUL_VAL_ 500 LeafA Mid 2-2;\nSG_MUL_VAL_ 500 LeafB Mid 3-4;\n\
SG_MUL_VAL_ 500 Other Top 0-0;\n\
SIG_VALTYPE_ 501 F32 : 1;\nSIG_VALTYPE_ 501 F32b : 1;\nSIG_VALTYPE_ 502 F64 : 2;\n";

#[test]
fn extended_multiplexing_and_float_signals_as_cantools_has_them() {
    let frames = [
        // Top 1 -> Mid; Mid 2 -> LeafA, Mid 4 -> LeafB (its range 3-4); Top 0 -> Other.
        "1F4#0102AABB00000000",
        "1F4#0104AABB00000000",
        "1F4#0009AABB00000000",
        // IEEE single 1.5 and (3.25 x 2 + 1); a Motorola double.
        "1F5#0000C03F00005040",
        "1F6#4005BF0A8B145769",
    ];
    let encodes: Vec<(&str, Value)> = vec![
        ("Floats", json!({"F32": 0.1, "F32b": 7.0})),
        ("Double", json!({"F64": 1e300})),
        ("Double", json!({"F64": -2.5})),
    ];
    agree_with_cantools(
        "dbc-ext-mux",
        EXT_MUX_AND_FLOATS.as_bytes(),
        "utf-8",
        &frames,
        &encodes,
    );
}

#[test]
fn an_id_beyond_29_bits_is_an_error_naming_the_message_and_line() {
    let d = scratch("dbc-id-range");
    let dbc = d.join("bad.dbc");
    std::fs::write(
        &dbc,
        "VERSION \"\"\n\nNS_ :\n\nBS_:\n\nBU_: ECU\n\nBO_ 1075054137 TooBig: 8 ECU\n SG_ A : 0|8@1+ (1,0) [0|0] \"\" ECU\n",
    )
    .unwrap();
    let out = Command::new(exe("io-bridge"))
        .args([
            "decode",
            "--dbc",
            dbc.to_str().unwrap(),
            "--frame",
            "123#00",
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("line 9: message TooBig") && err.contains("beyond 29 bits"),
        "{err}"
    );
}

const J1939: &str = "VERSION \"\"\n\nNS_ :\n\nBS_:\n\nBU_: ECU\n\n\
BO_ 2565866496 EEC1: 8 ECU\n SG_ EngineSpeed : 24|16@1+ (0.125,0) [0|8031.875] \"rpm\" ECU\n\n\
BO_ 2348810489 TSC1: 8 ECU\n SG_ RequestedSpeed : 8|16@1+ (0.125,0) [0|8031.875] \"rpm\" ECU\n\n\
BA_DEF_ BO_ \"VFrameFormat\" ENUM \"StandardCAN\",\"ExtendedCAN\",\"reserved\",\"J1939PG\";\n\
BA_DEF_DEF_ \"VFrameFormat\" \"StandardCAN\";\n\
BA_ \"VFrameFormat\" BO_ 2565866496 3;\nBA_ \"VFrameFormat\" BO_ 2348810489 3;\n";

#[test]
fn j1939_groups_match_by_pgn_from_any_source_and_priority() {
    let frames = [
        // EEC1 (PGN 0xF004, PDU2) as defined, then from source 0xEE at priority 3.
        "0CF00400#00000068130000FF",
        "0CF004EE#00000068130000FF",
        "18F00417#0000000000000000",
        // TSC1 (PGN 0, PDU1): to destination 0x03 from 0xAB; the destination is not the PGN.
        "0C0003AB#00D0070000000000",
    ];
    agree_with_cantools("dbc-j1939", J1939.as_bytes(), "utf-8", &frames, &[]);
    assert_eq!(io_bridge::dbc::j1939_pgn(0x18FEF1AB), 0xFEF1);
    assert_eq!(io_bridge::dbc::j1939_pgn(0x0C0003AB), 0);
    // The data page and reserved bits are the PGN's (cantools: 0x1fef1, 0x3ea00).
    assert_eq!(io_bridge::dbc::j1939_pgn(0x19FEF1AB), 0x1FEF1);
    assert_eq!(io_bridge::dbc::j1939_pgn(0x1BEA00AB), 0x3EA00);
    // The bridge's mapping matches a J1939 group the same way: a pedal group from any source.
    let (db, _) = io_bridge::dbc::Database::parse(J1939).unwrap();
    let m = io_bridge::mapping::Mapping::from_toml(
        "[pedal]\nmessage = \"EEC1\"\npedal_pct = \"EngineSpeed\"\n",
        db,
    )
    .unwrap();
    let f = io_bridge::CanFrame::parse_compact("0CF004EE#0000006813000000").unwrap();
    let (p, _) = m.decode_pedal(&f).expect("a pedal frame").unwrap();
    assert_eq!(p.pedal_pct, 0x1368 as f64 * 0.125);
    // Not J1939: an id that is not the message's is no message.
    let d = scratch("dbc-j1939-plain");
    let dbc = d.join("plain.dbc");
    std::fs::write(
        &dbc,
        J1939.replace("BO_ 2565866496 3;", "BO_ 2565866496 1;"),
    )
    .unwrap();
    let out = Command::new(exe("io-bridge"))
        .args([
            "decode",
            "--dbc",
            dbc.to_str().unwrap(),
            "--frame",
            "0CF004EE#00",
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
}

const FD: &str = "VERSION \"\"\n\nNS_ :\n\nBS_:\n\nBU_: ECU\n\n\
BO_ 1200 Radar: 64 ECU\n SG_ Head : 0|8@1+ (1,0) [0|255] \"\" ECU\n\
 SG_ Range : 400|16@1+ (0.01,0) [0|655.35] \"m\" ECU\n SG_ Tail64 : 448|64@1+ (1,0) [0|18446744073709551615] \"\" ECU\n\n\
BO_ 2147484929 Wide: 12 ECU\n SG_ W : 64|32@1- (1,0) [-2147483648|2147483647] \"\" ECU\n\n\
BA_DEF_ BO_ \"VFrameFormat\" ENUM \"StandardCAN\",\"ExtendedCAN\",\"reserved\",\"J1939PG\",\"reserved\",\"reserved\",\"reserved\",\"reserved\",\"reserved\",\"reserved\",\"reserved\",\"reserved\",\"reserved\",\"reserved\",\"StandardCAN_FD\",\"ExtendedCAN_FD\";\n\
BA_ \"VFrameFormat\" BO_ 1200 14;\nBA_ \"VFrameFormat\" BO_ 2147484929 15;\n";

#[test]
fn can_fd_messages_decode_and_encode_as_cantools_does() {
    let data64: String = (0..64)
        .map(|i| format!("{:02X}", (i * 37 + 11) % 256))
        .collect();
    let frames = [
        format!("4B0##1{data64}"),
        "00000501##00000000000000000FFFFFF7F".to_string(),
    ];
    let frames: Vec<&str> = frames.iter().map(String::as_str).collect();
    let encodes: Vec<(&str, Value)> = vec![
        (
            "Radar",
            json!({"Head": 7, "Range": 123.45, "Tail64": 18446744073709551615u64}),
        ),
        ("Wide", json!({"W": -2147483648i64})),
    ];
    agree_with_cantools("dbc-fd", FD.as_bytes(), "utf-8", &frames, &encodes);
}

/// The README's example of mapping a foreign ECU's DBC is a mapping the bench accepts (on a DBC
/// with those messages), so the documentation cannot drift from the format.
#[test]
fn the_readme_mapping_example_maps_a_foreign_dbc() {
    let readme = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../README.md"),
    )
    .unwrap();
    let after = readme
        .split("a foreign ECU's DBC is used by writing")
        .nth(1)
        .expect("the README's mapping section");
    let toml = after
        .split("```toml\n")
        .nth(1)
        .and_then(|b| b.split("```").next())
        .expect("a toml block");
    let dbc = "VERSION \"\"\n\nNS_ :\n\nBS_:\n\nBU_: ECU\n\n\
BO_ 100 AccelPedal: 4 ECU\n SG_ PedalPos : 0|10@1+ (0.1,0) [0|100] \"%\" ECU\n SG_ BrakeTq : 16|14@1+ (1,0) [0|10000] \"Nm\" ECU\n SG_ AliveCtr : 10|4@1+ (1,0) [0|15] \"\" ECU\n\n\
BO_ 200 VehicleDyn: 8 ECU\n SG_ VehSpd : 0|16@1+ (0.01,0) [0|655.35] \"m/s\" ECU\n SG_ LongAcc : 16|16@1- (0.001,0) [-32.768|32.767] \"m/s^2\" ECU\n SG_ StepCtr : 32|8@1+ (1,0) [0|255] \"\" ECU\n\n\
BO_ 300 HybridTorqueReq: 8 ECU\n SG_ EngTqReq : 0|16@1- (0.1,0) [-3276.8|3276.7] \"Nm\" ECU\n SG_ FrontMotTqReq : 16|16@1- (0.1,0) [-3276.8|3276.7] \"Nm\" ECU\n SG_ RearMotTqReq : 32|16@1- (0.1,0) [-3276.8|3276.7] \"Nm\" ECU\n SG_ EchoCtr : 48|8@1+ (1,0) [0|255] \"\" ECU\n";
    let (db, warnings) = io_bridge::dbc::Database::parse(dbc).unwrap();
    assert!(warnings.is_empty(), "{warnings:?}");
    let m = io_bridge::mapping::Mapping::from_toml(toml, db).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(m.counter_modulus(), 256);
}
