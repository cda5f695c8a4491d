//! musclespace: samples the solution space of muscle activations in
//! musculoskeletal gait simulations. This crate holds all IO (CLI, config,
//! input readers, solver glue, outputs); the samplers live in
//! `musclespace-samplers`.

#![deny(dead_code)]

pub mod campaign;
pub mod checks;
pub mod cli;
pub mod commands;
pub mod config;
pub mod error;
pub mod example;
pub mod exit;
pub mod files;
pub mod inputs;
pub mod joint_force;
pub mod load;
pub mod output;
pub mod pipeline;
pub mod plot;
pub mod problem;
pub mod progress;
pub mod reducers;
pub mod resources;
pub mod static_opt;
pub mod stream;
