//! The README's FMU mapping example is a mapping the bench accepts, so the documentation cannot
//! drift from the format.

#[test]
fn the_readme_fmu_mapping_example_parses() {
    let readme = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../README.md"),
    )
    .unwrap();
    let toml = readme
        .split("A mapping file renames and sets")
        .nth(1)
        .and_then(|a| a.split("```toml\n").nth(1))
        .and_then(|b| b.split("```").next())
        .expect("the README's FMU mapping block");
    let m = hil_fmu::FmuMapping::from_toml_str(toml, "README.md").unwrap_or_else(|e| panic!("{e}"));
    assert!(m.check_units);
    assert_eq!(m.fmu_name("accel_mps2"), "a_meas");
    assert_eq!(m.parameters.get("kp_nm_per_mps2"), Some(&800.0));
    m.check_names(
        std::path::Path::new("README.md"),
        &hil_fmu::CONTROLLER_INPUTS,
    )
    .unwrap();
}
