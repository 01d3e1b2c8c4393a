//! plant fmu
