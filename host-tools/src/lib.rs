//! Workstation side of Foresight: data, the built-in task, training, metrics and the CLI.

pub mod baselines;
pub mod cli;
pub mod data;
pub mod labels;
pub mod metrics;
pub mod peers;
pub mod pipeline;
pub mod plot;
pub mod policy;
pub mod robosuite;
pub mod rounds;
pub mod shadow;
pub mod sim;
pub mod train;
pub mod tree_head;
