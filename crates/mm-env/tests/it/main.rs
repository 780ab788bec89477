//! Integration tests of the simulator.

mod cases;
mod determinism;
mod local_map;
