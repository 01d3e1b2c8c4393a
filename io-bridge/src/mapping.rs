//! Which CAN message and signal carries what: the driver's pedal and brake, a mode request, the
//! plant's outputs (sent every step, in the listed order; the last message of a step is the one
//! an ECU computes on), and an external ECU's torque requests. TOML, checked against a
//! [`Database`]; [`DEFAULT_MAPPING_TOML`] maps the embedded [`crate::dbc::BENCH_DBC`].
//!
//! Plant values: `speed_mps`, `accel_mps2`, `pedal_pct`, `speed_ice_rad_s`, `speed_fem_rad_s`,
//! `speed_rem_rad_s`, `speed_front_wheels_rad_s`, `speed_rear_wheels_rad_s`, `step_counter` (the step k modulo the signal's range: the ECU echoes it in
//! its torque request, so the bench knows which step a request answers) and `status` (0 running,
//! 1 safe state, 2 end).
//!
//! ```
//! use io_bridge::mapping::{Mapping, PlantValues};
//! let m = Mapping::bench_default();
//! let v = PlantValues { step: 17, speed_mps: 3.0, accel_mps2: 1.25, ..Default::default() };
//! let mut frames = Vec::new();
//! m.encode_state(&v, &mut frames);
//! let mut back = PlantValues::default();
//! let mut last = false;
//! for f in &frames { last = m.decode_state(f, &mut back).unwrap().unwrap(); }
//! assert!(last, "the last state frame of a step triggers the ECU");
//! assert_eq!((back.step, back.accel_mps2), (17 % 16, 1.25));
//! ```

use std::collections::BTreeMap;

use serde::Deserialize;

use crate::CanFrame;
use crate::dbc::{CodecError, Database, Message, Mux};

/// Whether `f` is a frame of message `m`: its id, or for a J1939 group its PGN from any source
/// address and priority (as [`Database::message_of`] matches them).
fn is_frame_of(f: &CanFrame, m: &crate::dbc::Message) -> bool {
    (f.id == m.id && f.extended == m.extended)
        || (m.j1939 && f.extended && crate::dbc::j1939_pgn(f.id) == crate::dbc::j1939_pgn(m.id))
}

/// The embedded mapping of the bench's own DBC.
pub const DEFAULT_MAPPING_TOML: &str = r#"# Signal mapping of the bench's own DBC (io-bridge/src/bench.dbc).
[pedal]
message = "PedalCommand"
pedal_pct = "PedalPosition"
brake_torque_nm = "BrakeTorque"
counter = "PedalCounter"

[mode_request]
message = "DriveModeRequest"
signal = "ModeRequest"

# Sent every step, in this order; the ECU computes when the last one arrives.
[[state]]
message = "MachineSpeeds"
page = 0
signals = { SpeedIce = "speed_ice_rad_s", SpeedFem = "speed_fem_rad_s" }

[[state]]
message = "MachineSpeeds"
page = 1
signals = { SpeedRem = "speed_rem_rad_s" }

[[state]]
message = "WheelSpeeds"
signals = { WheelSpeedFront = "speed_front_wheels_rad_s", WheelSpeedRear = "speed_rear_wheels_rad_s" }

[[state]]
message = "VehicleState"
signals = { VehicleSpeed = "speed_mps", VehicleAccel = "accel_mps2", PedalEcho = "pedal_pct", StateCounter = "step_counter", StateStatus = "status" }

[ecu]
message = "TorqueRequest"
torque_ice_nm = "TorqueIce"
torque_fem_nm = "TorqueFem"
torque_rem_nm = "TorqueRem"
counter = "TorqueCounter"

# What the ECU states it was designed for (mode index, hash of its vehicle parameters): the
# bench checks it against its own and refuses a run with another.
[identity]
message = "EcuIdentity"
mode = "EcuMode"
config_hash = "EcuConfigHash"
"#;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PedalSpec {
    message: String,
    pedal_pct: String,
    brake_torque_nm: Option<String>,
    counter: Option<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SignalSpec {
    message: String,
    signal: String,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct StateSpec {
    message: String,
    page: Option<u64>,
    signals: BTreeMap<String, String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct EcuSpec {
    message: String,
    torque_ice_nm: Option<String>,
    torque_fem_nm: Option<String>,
    torque_rem_nm: Option<String>,
    counter: String,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct IdentitySpec {
    message: String,
    mode: String,
    config_hash: String,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct MappingSpec {
    pedal: Option<PedalSpec>,
    mode_request: Option<SignalSpec>,
    #[serde(default)]
    state: Vec<StateSpec>,
    ecu: Option<EcuSpec>,
    identity: Option<IdentitySpec>,
}

/// What an ECU states it was designed for.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, schemars::JsonSchema,
)]
pub struct EcuIdentity {
    /// The mode's index (0 cs-series, 1 cd, 2 cs-parallel).
    pub mode: u64,
    /// The first 32 bits of the SHA-256 of its vehicle parameters.
    pub config_hash: u64,
}

/// A plant value a state frame carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlantSignal {
    /// Vehicle speed, m/s.
    SpeedMps,
    /// Vehicle acceleration, m/s^2.
    AccelMps2,
    /// Pedal, %.
    PedalPct,
    /// ICE, FEM, REM speed, rad/s.
    MachineSpeed(usize),
    /// Front, rear wheel speed, rad/s.
    WheelSpeed(usize),
    /// Step k modulo the signal's range.
    StepCounter,
    /// 0 running, 1 safe state, 2 end.
    Status,
}

impl PlantSignal {
    fn parse(s: &str) -> Option<PlantSignal> {
        Some(match s {
            "speed_mps" => PlantSignal::SpeedMps,
            "accel_mps2" => PlantSignal::AccelMps2,
            "pedal_pct" => PlantSignal::PedalPct,
            "speed_ice_rad_s" => PlantSignal::MachineSpeed(0),
            "speed_fem_rad_s" => PlantSignal::MachineSpeed(1),
            "speed_rem_rad_s" => PlantSignal::MachineSpeed(2),
            "speed_front_wheels_rad_s" => PlantSignal::WheelSpeed(0),
            "speed_rear_wheels_rad_s" => PlantSignal::WheelSpeed(1),
            "step_counter" => PlantSignal::StepCounter,
            "status" => PlantSignal::Status,
            _ => return None,
        })
    }
}

/// The plant's values of one step.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PlantValues {
    /// Step k (decoded: k modulo the counter's range).
    pub step: u64,
    /// m/s.
    pub speed_mps: f64,
    /// m/s^2.
    pub accel_mps2: f64,
    /// %.
    pub pedal_pct: f64,
    /// ICE, FEM, REM, rad/s.
    pub machine_speed_rad_s: [f64; 3],
    /// Front, rear wheels, rad/s.
    pub wheel_speed_rad_s: [f64; 2],
    /// 0 running, 1 safe state, 2 end.
    pub status: f64,
}

/// A decoded pedal frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PedalInput {
    /// %.
    pub pedal_pct: f64,
    /// Nm (0 when not mapped).
    pub brake_torque_nm: f64,
    /// Rolling counter (0 when not mapped).
    pub counter: u64,
}

/// A decoded torque request.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TorqueRequest {
    /// ICE, FEM, REM, Nm (0 for a machine not mapped).
    pub torque_nm: [f64; 3],
    /// The step counter it answers.
    pub counter: u64,
}

/// A mapping that does not fit its DBC.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("mapping: {0}")]
pub struct MappingError(pub String);

#[derive(Debug, Clone)]
struct StateMsg {
    msg: usize,
    page: Option<(usize, u64)>,
    signals: Vec<(usize, PlantSignal)>,
    // Sent at steps k with k % every == 0: the message's GenMsgCycleTime in 1 ms steps.
    every: u64,
}

/// A mapping resolved against its database (indices, no lookups by name at run time).
#[derive(Debug, Clone)]
pub struct Mapping {
    db: Database,
    pedal: Option<(usize, usize, Option<usize>, Option<usize>)>,
    mode: Option<(usize, usize)>,
    state: Vec<StateMsg>,
    ecu: Option<(usize, [Option<usize>; 3], usize)>,
    identity: Option<(usize, usize, usize)>,
}

fn find_msg(db: &Database, key: &str, name: &str) -> Result<usize, MappingError> {
    db.messages
        .iter()
        .position(|m| m.name == name)
        .ok_or_else(|| MappingError(format!("{key}: no message {name:?} in the DBC")))
}

fn find_sig(db: &Database, key: &str, msg: usize, name: &str) -> Result<usize, MappingError> {
    let m = &db.messages[msg];
    m.signals
        .iter()
        .position(|s| s.name == name)
        .ok_or_else(|| MappingError(format!("{key}: message {} has no signal {name:?}", m.name)))
}

impl Mapping {
    /// The embedded mapping on the embedded database.
    pub fn bench_default() -> Mapping {
        Mapping::from_toml(DEFAULT_MAPPING_TOML, Database::bench_default())
            .expect("the embedded mapping fits the embedded DBC")
    }

    /// Parses a mapping and checks every name against `db`; errors name the key.
    pub fn from_toml(text: &str, db: Database) -> Result<Mapping, MappingError> {
        let spec: MappingSpec = toml::from_str(text).map_err(|e| MappingError(e.to_string()))?;
        let pedal = match &spec.pedal {
            None => None,
            Some(p) => {
                let m = find_msg(&db, "pedal.message", &p.message)?;
                let s = find_sig(&db, "pedal.pedal_pct", m, &p.pedal_pct)?;
                let b = p
                    .brake_torque_nm
                    .as_deref()
                    .map(|n| find_sig(&db, "pedal.brake_torque_nm", m, n))
                    .transpose()?;
                let c = p
                    .counter
                    .as_deref()
                    .map(|n| find_sig(&db, "pedal.counter", m, n))
                    .transpose()?;
                Some((m, s, b, c))
            }
        };
        let mode = match &spec.mode_request {
            None => None,
            Some(r) => {
                let m = find_msg(&db, "mode_request.message", &r.message)?;
                Some((m, find_sig(&db, "mode_request.signal", m, &r.signal)?))
            }
        };
        let identity = match &spec.identity {
            None => None,
            Some(r) => {
                let m = find_msg(&db, "identity.message", &r.message)?;
                Some((
                    m,
                    find_sig(&db, "identity.mode", m, &r.mode)?,
                    find_sig(&db, "identity.config_hash", m, &r.config_hash)?,
                ))
            }
        };
        let mut state = Vec::new();
        for (i, st) in spec.state.iter().enumerate() {
            let key = format!("state[{i}]");
            let m = find_msg(&db, &format!("{key}.message"), &st.message)?;
            let msg = &db.messages[m];
            let page = match (
                st.page,
                msg.signals.iter().position(|s| s.mux == Mux::Multiplexor),
            ) {
                (Some(p), Some(sw)) => Some((sw, p)),
                (Some(_), None) => {
                    return Err(MappingError(format!(
                        "{key}.page: message {} is not multiplexed",
                        msg.name
                    )));
                }
                (None, Some(_)) => {
                    return Err(MappingError(format!(
                        "{key}.page: message {} is multiplexed: say which page",
                        msg.name
                    )));
                }
                (None, None) => None,
            };
            let mut signals = Vec::new();
            for (sig, value) in &st.signals {
                let s = find_sig(&db, &format!("{key}.signals.{sig}"), m, sig)?;
                if let (Mux::Multiplexed(v), Some((_, p))) = (msg.signals[s].mux, page)
                    && v != p
                {
                    return Err(MappingError(format!(
                        "{key}.signals.{sig}: the signal is on page {v}, not {p}"
                    )));
                }
                let ps = PlantSignal::parse(value).ok_or_else(|| {
                    MappingError(format!(
                        "{key}.signals.{sig}: unknown plant value {value:?} (speed_mps, accel_mps2, pedal_pct, speed_ice_rad_s, speed_fem_rad_s, speed_rem_rad_s, speed_front_wheels_rad_s, speed_rear_wheels_rad_s, step_counter, status)"
                    ))
                })?;
                signals.push((s, ps));
            }
            state.push(StateMsg {
                msg: m,
                page,
                signals,
                every: msg.cycle_time_ms.unwrap_or(1).max(1) as u64,
            });
        }
        let ecu = match &spec.ecu {
            None => None,
            Some(e) => {
                let m = find_msg(&db, "ecu.message", &e.message)?;
                let t = |k: &str, n: &Option<String>| {
                    n.as_deref().map(|n| find_sig(&db, k, m, n)).transpose()
                };
                let torque = [
                    t("ecu.torque_ice_nm", &e.torque_ice_nm)?,
                    t("ecu.torque_fem_nm", &e.torque_fem_nm)?,
                    t("ecu.torque_rem_nm", &e.torque_rem_nm)?,
                ];
                Some((m, torque, find_sig(&db, "ecu.counter", m, &e.counter)?))
            }
        };
        Ok(Mapping {
            db,
            pedal,
            mode,
            state,
            ecu,
            identity,
        })
    }

    /// Whether the mapping carries an ECU's identity (then the bench checks it).
    pub fn has_identity(&self) -> bool {
        self.identity.is_some()
    }

    /// The ECU side: its identity frame.
    pub fn encode_identity(&self, id: &EcuIdentity) -> Result<CanFrame, MappingError> {
        let (mi, ms, hs) = self
            .identity
            .ok_or_else(|| MappingError("no [identity] section".into()))?;
        let m = self.msg(mi);
        let mut f = m.empty_frame();
        for (si, v) in [(ms, id.mode), (hs, id.config_hash)] {
            let s = &m.signals[si];
            s.put_raw(&mut f.data, v % (1u64 << s.size.min(63)));
        }
        Ok(f)
    }

    /// An ECU's identity, if `f` is its frame.
    pub fn decode_identity(&self, f: &CanFrame) -> Option<EcuIdentity> {
        let (mi, ms, hs) = self.identity?;
        let m = self.msg(mi);
        if !is_frame_of(f, m) || f.rtr || f.error || f.dlc < m.size {
            return None;
        }
        Some(EcuIdentity {
            mode: m.signals[ms].raw(&f.data),
            config_hash: m.signals[hs].raw(&f.data),
        })
    }

    /// The database.
    pub fn database(&self) -> &Database {
        &self.db
    }

    fn msg(&self, i: usize) -> &Message {
        &self.db.messages[i]
    }

    /// The state messages due at step `v.step` as frames (appended to `out`, which the caller
    /// keeps and clears: no allocation once it has grown): each message every `GenMsgCycleTime`
    /// ms of 1 ms steps (every step without one). Returns how many values were clamped.
    pub fn encode_state(&self, v: &PlantValues, out: &mut Vec<CanFrame>) -> usize {
        let mut clamped = 0;
        for st in self
            .state
            .iter()
            .filter(|st| v.step.is_multiple_of(st.every))
        {
            let m = self.msg(st.msg);
            let mut f = m.empty_frame();
            if let Some((sw, p)) = st.page {
                let s = &m.signals[sw];
                if let Ok((raw, _)) = s.to_raw(p as f64 * s.factor + s.offset) {
                    s.put_raw(&mut f.data, raw);
                }
            }
            for &(si, ps) in &st.signals {
                let s = &m.signals[si];
                let value = match ps {
                    PlantSignal::SpeedMps => v.speed_mps,
                    PlantSignal::AccelMps2 => v.accel_mps2,
                    PlantSignal::PedalPct => v.pedal_pct,
                    PlantSignal::MachineSpeed(i) => v.machine_speed_rad_s[i],
                    PlantSignal::WheelSpeed(i) => v.wheel_speed_rad_s[i],
                    PlantSignal::Status => v.status,
                    PlantSignal::StepCounter => {
                        let modulus = 1u64 << s.size.min(63);
                        s.put_raw(&mut f.data, v.step % modulus);
                        continue;
                    }
                };
                match s.to_raw(value) {
                    Ok((raw, c)) => {
                        clamped += c as usize;
                        s.put_raw(&mut f.data, raw);
                    }
                    // A NaN never reaches the bus: the field stays 0, and is counted.
                    Err(_) => clamped += 1,
                }
            }
            out.push(f);
        }
        clamped
    }

    /// The ECU side: folds a state frame into `v`. `None`: not a state frame; `Some(Ok(true))`:
    /// the step's last state frame (compute now).
    pub fn decode_state(
        &self,
        f: &CanFrame,
        v: &mut PlantValues,
    ) -> Option<Result<bool, CodecError>> {
        let m = self.db.message_of(f)?;
        let mut any = false;
        for (i, st) in self.state.iter().enumerate() {
            let sm = self.msg(st.msg);
            if sm.id != m.id || sm.extended != m.extended {
                continue;
            }
            // A state message, perhaps of a page not mapped.
            any = true;
            if let Some((sw, p)) = st.page
                && sm.signals[sw].raw(&f.data) != p
            {
                continue;
            }
            if f.dlc < sm.size {
                return Some(Err(CodecError::WrongDlc {
                    name: sm.name.clone(),
                    dlc: f.dlc,
                    size: sm.size,
                }));
            }
            for &(si, ps) in &st.signals {
                let s = &sm.signals[si];
                let x = s.decode(&f.data);
                match ps {
                    PlantSignal::SpeedMps => v.speed_mps = x,
                    PlantSignal::AccelMps2 => v.accel_mps2 = x,
                    PlantSignal::PedalPct => v.pedal_pct = x,
                    PlantSignal::MachineSpeed(i) => v.machine_speed_rad_s[i] = x,
                    PlantSignal::WheelSpeed(i) => v.wheel_speed_rad_s[i] = x,
                    PlantSignal::Status => v.status = x,
                    PlantSignal::StepCounter => v.step = s.raw(&f.data),
                }
            }
            return Some(Ok(i + 1 == self.state.len()));
        }
        if any { Some(Ok(false)) } else { None }
    }

    /// The modulus of the step counter the ECU echoes (1 when none is mapped).
    pub fn counter_modulus(&self) -> u64 {
        self.ecu
            .map(|(m, _, c)| 1u64 << self.msg(m).signals[c].size.min(63))
            .unwrap_or(1)
    }

    /// The ECU side: a torque request frame.
    pub fn encode_torque(&self, t: &TorqueRequest) -> Result<CanFrame, MappingError> {
        let (mi, sigs, ci) = self.ecu.ok_or_else(|| {
            MappingError("no [ecu] section: torque requests are not mapped".into())
        })?;
        let m = self.msg(mi);
        let mut f = m.empty_frame();
        for (i, s) in sigs.iter().enumerate() {
            if let Some(si) = s {
                let s = &m.signals[*si];
                let (raw, _) = s.to_raw(t.torque_nm[i]).unwrap_or((0, true));
                s.put_raw(&mut f.data, raw);
            }
        }
        let c = &m.signals[ci];
        c.put_raw(&mut f.data, t.counter % (1u64 << c.size.min(63)));
        Ok(f)
    }

    /// A torque request, if `f` is one: values clamped to the signals' ranges.
    pub fn decode_torque(&self, f: &CanFrame) -> Option<Result<TorqueRequest, CodecError>> {
        let (mi, sigs, ci) = self.ecu?;
        let m = self.msg(mi);
        if !is_frame_of(f, m) || f.rtr || f.error {
            return None;
        }
        if f.dlc < m.size {
            return Some(Err(CodecError::WrongDlc {
                name: m.name.clone(),
                dlc: f.dlc,
                size: m.size,
            }));
        }
        let mut t = TorqueRequest {
            torque_nm: [0.0; 3],
            counter: m.signals[ci].raw(&f.data),
        };
        for (i, s) in sigs.iter().enumerate() {
            if let Some(si) = s {
                let s = &m.signals[*si];
                let mut x = s.decode(&f.data);
                if s.min < s.max {
                    x = x.clamp(s.min, s.max);
                }
                t.torque_nm[i] = x;
            }
        }
        Some(Ok(t))
    }

    /// The pedal side: a pedal frame.
    pub fn encode_pedal(&self, p: &PedalInput) -> Result<CanFrame, MappingError> {
        let (mi, ps, bs, cs) = self
            .pedal
            .ok_or_else(|| MappingError("no [pedal] section".into()))?;
        let m = self.msg(mi);
        let mut f = m.empty_frame();
        let put = |f: &mut CanFrame, si: usize, x: f64| {
            let s = &m.signals[si];
            let (raw, _) = s.to_raw(x).unwrap_or((0, true));
            s.put_raw(&mut f.data, raw);
        };
        put(&mut f, ps, p.pedal_pct);
        if let Some(b) = bs {
            put(&mut f, b, p.brake_torque_nm);
        }
        if let Some(c) = cs {
            let s = &m.signals[c];
            s.put_raw(&mut f.data, p.counter % (1u64 << s.size.min(63)));
        }
        Ok(f)
    }

    /// A pedal input, if `f` is a pedal frame: values clamped to the signals' ranges (an
    /// out-of-range value is flagged by the second field).
    pub fn decode_pedal(&self, f: &CanFrame) -> Option<Result<(PedalInput, bool), CodecError>> {
        let (mi, ps, bs, cs) = self.pedal?;
        let m = self.msg(mi);
        if !is_frame_of(f, m) || f.rtr || f.error {
            return None;
        }
        if f.dlc < m.size {
            return Some(Err(CodecError::WrongDlc {
                name: m.name.clone(),
                dlc: f.dlc,
                size: m.size,
            }));
        }
        let mut flagged = false;
        let mut get = |si: usize| {
            let s = &m.signals[si];
            let x = s.decode(&f.data);
            if s.min < s.max && !(s.min..=s.max).contains(&x) {
                flagged = true;
                x.clamp(s.min, s.max)
            } else {
                x
            }
        };
        let pedal_pct = get(ps);
        let brake_torque_nm = bs.map_or(0.0, &mut get);
        let counter = cs.map_or(0, |c| m.signals[c].raw(&f.data));
        Some(Ok((
            PedalInput {
                pedal_pct,
                brake_torque_nm,
                counter,
            },
            flagged,
        )))
    }

    /// A mode request (the raw value and its name in the value table), if `f` is one.
    pub fn decode_mode(&self, f: &CanFrame) -> Option<(i128, Option<String>)> {
        let (mi, si) = self.mode?;
        let m = self.msg(mi);
        if !is_frame_of(f, m) || f.dlc < m.size {
            return None;
        }
        let s = &m.signals[si];
        let raw = s.raw_int(s.raw(&f.data));
        Some((raw, s.value_name(raw).map(str::to_string)))
    }

    /// Cycle time of the pedal message, ms.
    pub fn pedal_cycle_ms(&self) -> Option<u32> {
        self.pedal.and_then(|(m, ..)| self.msg(m).cycle_time_ms)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn torque_and_pedal_round_trip() {
        let m = Mapping::bench_default();
        let t = TorqueRequest {
            torque_nm: [12.3, -45.6, 249.9],
            counter: 21,
        };
        let f = m.encode_torque(&t).unwrap();
        let back = m.decode_torque(&f).unwrap().unwrap();
        assert_eq!(back.counter, 21 % 16);
        for i in 0..3 {
            assert!((back.torque_nm[i] - t.torque_nm[i]).abs() <= 0.05 + 1e-9);
        }
        let p = PedalInput {
            pedal_pct: 40.0,
            brake_torque_nm: 100.0,
            counter: 3,
        };
        let f = m.encode_pedal(&p).unwrap();
        assert_eq!(m.decode_pedal(&f).unwrap().unwrap(), (p, false));
        // A short frame is rejected, not decoded.
        let mut short = f;
        short.dlc = 2;
        assert!(m.decode_pedal(&short).unwrap().is_err());
    }

    #[test]
    fn bad_mappings_name_the_key() {
        let db = Database::bench_default;
        let e = Mapping::from_toml("[pedal]\nmessage = \"Nope\"\npedal_pct = \"x\"\n", db())
            .unwrap_err();
        assert!(e.0.contains("pedal.message") && e.0.contains("Nope"), "{e}");
        let e = Mapping::from_toml(
            "[[state]]\nmessage = \"VehicleState\"\nsignals = { VehicleSpeed = \"warp\" }\n",
            db(),
        )
        .unwrap_err();
        assert!(e.0.contains("state[0].signals.VehicleSpeed"), "{e}");
        let e = Mapping::from_toml(
            "[[state]]\nmessage = \"MachineSpeeds\"\nsignals = { SpeedRem = \"speed_rem_rad_s\" }\n",
            db(),
        )
        .unwrap_err();
        assert!(e.0.contains("say which page"), "{e}");
        let e = Mapping::from_toml("[pedal]\nmesage = 1\n", db()).unwrap_err();
        assert!(e.0.contains("mesage"), "{e}");
    }

    #[test]
    fn state_messages_follow_their_cycle_time() {
        let dbc = crate::dbc::BENCH_DBC.replace(
            "BA_ \"GenMsgCycleTime\" BO_ 512 1;",
            "BA_ \"GenMsgCycleTime\" BO_ 512 10;",
        );
        let db = Database::parse(&dbc).unwrap().0;
        let m = Mapping::from_toml(DEFAULT_MAPPING_TOML, db).unwrap();
        let mut sent = [0usize; 2];
        for k in 0..100 {
            let mut out = Vec::new();
            m.encode_state(
                &PlantValues {
                    step: k,
                    ..Default::default()
                },
                &mut out,
            );
            sent[0] += out.iter().filter(|f| f.id == 0x201).count();
            sent[1] += out.iter().filter(|f| f.id == 0x200).count();
        }
        assert_eq!(
            sent,
            [200, 10],
            "MachineSpeeds every 1 ms (2 pages), VehicleState every 10 ms"
        );
    }

    #[test]
    fn nan_never_reaches_the_bus() {
        let m = Mapping::bench_default();
        let v = PlantValues {
            accel_mps2: f64::NAN,
            ..Default::default()
        };
        let mut out = Vec::new();
        assert!(m.encode_state(&v, &mut out) >= 1);
        let mut back = PlantValues::default();
        for f in &out {
            m.decode_state(f, &mut back).unwrap().unwrap();
        }
        assert_eq!(back.accel_mps2, 0.0);
    }
}
