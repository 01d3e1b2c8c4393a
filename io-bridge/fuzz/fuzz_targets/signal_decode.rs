#![no_main]
use std::sync::OnceLock;

static DB: OnceLock<io_bridge::dbc::Database> = OnceLock::new();

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let db = DB.get_or_init(io_bridge::dbc::Database::bench_default);
    io_bridge::fuzzing::signal_decode(db, data)
});
