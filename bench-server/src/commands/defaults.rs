//! `defaults` and `schema`: the embedded files and the report's JSON Schema.

use anyhow::Result;

use crate::cli::DefaultsArg;

pub fn run(what: DefaultsArg) -> Result<()> {
    let paper;
    print!(
        "{}",
        match what {
            DefaultsArg::Params => plant::params::DEFAULT_PARAMS_TOML,
            DefaultsArg::Paper => {
                paper = plant::params::paper_toml();
                paper.as_str()
            }
            DefaultsArg::Scenario => hil_runtime::scenario::DEFAULT_SCENARIO_TOML,
            DefaultsArg::Controller => controller::DEFAULT_CONTROLLER_TOML,
            DefaultsArg::Budgets => bench_server::budget::DEFAULT_BUDGETS_TOML,
            DefaultsArg::Dbc => io_bridge::dbc::BENCH_DBC,
            DefaultsArg::Mapping => io_bridge::mapping::DEFAULT_MAPPING_TOML,
        }
    );
    Ok(())
}

pub fn schema() -> Result<()> {
    print!(
        "{}",
        super::pretty(&bench_server::report::RunReport::schema())?
    );
    Ok(())
}
