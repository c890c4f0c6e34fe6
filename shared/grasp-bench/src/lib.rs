//! The benches behind `grasp bench`: figures printed for people to compare, never asserted
//! (speed targets live here, not in timed tests). Kernels in this process ([`kernels`]), the
//! in-process detector against another build ([`detector`]), transports and cells
//! ([`pipeline`]), and what a slow disk costs a run ([`store`]).

pub mod detector;
pub mod kernels;
pub mod pipeline;
pub mod store;
