//! `bench-server`: runs, records and evaluates the HEV drivability bench. This file only parses
//! and dispatches: the schema is `cli.rs`, each subcommand is `commands/<name>.rs`, and what they
//! compute lives in the `bench-server` and `hil-runtime` libraries.

mod cli;
mod commands;

use std::process::ExitCode;

use clap::Parser;

use cli::{Cli, Cmd};

fn main() -> ExitCode {
    hil_runtime::rt::quiet_on_closed_stdout();
    let cli = Cli::parse();
    let r = match cli.cmd {
        Cmd::Simulate {
            controller,
            files,
            out,
            json,
        } => commands::simulate::run(&controller, &files, &out, json.json),
        Cmd::Metrics {
            trace,
            t0,
            t_end,
            tip,
            prominence,
            json,
        } => commands::metrics::run(&trace, t0, t_end, tip, prominence, json.json),
        Cmd::Validate {
            measured,
            simulated,
            mode,
            params,
            json,
        } => commands::validate::run(&measured, simulated.as_deref(), mode, &params, json.json),
        Cmd::Model { mode, params, json } => commands::model::run(mode, &params, json.json),
        Cmd::Run {
            controller,
            files,
            timing,
            run_id,
            external_wait_s,
            budgets,
            can,
            out,
            json,
        } => commands::run::run(
            &controller,
            &files,
            &commands::run::Extra {
                run_id,
                external_wait_s,
                budgets,
            },
            &timing,
            &can,
            &out,
            json.json,
        ),
        Cmd::Doctor { json } => commands::doctor::run(json.json),
        Cmd::Compare {
            transitions: true,
            robustness,
            spread,
            jobs,
            files,
            out,
            json,
            ..
        } => commands::compare::transitions(
            (robustness.then_some(spread), jobs),
            &files,
            &out,
            json.json,
        ),
        Cmd::Compare {
            robustness,
            spread,
            actuators,
            seeds,
            design_on,
            grid,
            case,
            jobs,
            files,
            out,
            json,
            ..
        } => commands::compare::run(
            commands::compare::Options {
                robustness,
                spread,
                actuators,
                seeds,
                design: design_on,
                extent: grid,
                case,
                jobs,
            },
            &files,
            &out,
            json.json,
        ),
        Cmd::Bench {
            which,
            round_trips,
            lockstep_seconds,
            realtime_seconds,
            fmu,
            external_cmd,
            out,
            json,
        } => commands::bench::run(
            &which,
            &commands::bench::Opts {
                round_trips,
                lockstep_seconds,
                realtime_seconds,
                fmu,
                external_cmd,
            },
            &out,
            json.json,
        ),
        Cmd::BenchPong { run_id, core } => {
            bench_server::bench::pong(&run_id, core).map_err(anyhow::Error::from)
        }
        Cmd::ExportFmu {
            mode,
            params,
            fmi,
            stop_time_s,
            out,
        } => commands::export_fmu::run(mode.mode, params.params.as_deref(), fmi, stop_time_s, &out),
        Cmd::Defaults { what } => commands::defaults::run(what),
        Cmd::Schema => commands::defaults::schema(),
    };
    match r {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            match e.downcast_ref::<commands::Verdict>() {
                Some(v) => ExitCode::from(v.code),
                None => ExitCode::FAILURE,
            }
        }
    }
}
