//! One integration binary (fast to link). Tests that need the shared OpenSim
//! fixtures skip with a message when `../shared` is absent.

mod architecture;
mod bad_input;
mod calibrate;
mod campaign;
mod centre;
mod cli;
mod closed_form;
mod config_errors;
mod configs;
mod constrained;
mod disk;
mod exporter;
mod fixtures;
mod input_checks;
mod joint_load;
mod memory;
mod reduce;
mod reliability;
mod reliability_round2;
mod run_reduce;
mod sampling;
mod solve_fixtures;
mod stop_rule;
mod stream;
mod two_term_tilt;
mod warm_start;
