//! A Franka FR3 control loop with the Foresight monitor inside its 1 kHz callback, run against
//! franka-sim through franka-rs (a pure-Rust libfranka client).
//!
//! - [`task`]: the task-like motion (joint-space waypoints: reach, descend, lift, transfer,
//!   descend, lift, return), the joint impedance torque law, the injected faults (a payload, a
//!   blocked joint) and the supervisor that takes over when the end effector leaves its path.
//! - [`observe`]: the monitor's observation from the robot state (end-effector pose with
//!   nalgebra, joint positions and velocities) and its action (the commanded torques).
//! - [`session`]: one connection's control loop: episodes back to back, the monitor stepped by
//!   `begin` + `advance(budget)` inside the callback, the recording, and robot-time statistics
//!   (missed cycles, `control_command_success_rate`, per-call cost).
//! - [`sim`]: starting and stopping franka-sim on 127.0.0.1 (`sim/launch.py`).

pub mod observe;
pub mod session;
pub mod sim;
pub mod task;
