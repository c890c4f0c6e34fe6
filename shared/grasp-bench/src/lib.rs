//! The benches behind `grasp bench`: figures printed for people to compare, never asserted
//! (speed targets live here, not in timed tests). Kernels in this process ([`kernels`]), the
//! in-process detector against another build ([`detector`]), transports and cells
//! ([`pipeline`]), and what a slow disk costs a run ([`store`]).

pub mod detector;
pub mod kernels;
pub mod pipeline;
pub mod store;

/// The median of `values` (sorted in place): the middle value, or the mean of the two middle
/// values of an even count, as every bench here reports it.
pub(crate) fn median(values: &mut [f64]) -> f64 {
    values.sort_by(f64::total_cmp);
    let n = values.len();
    assert!(n > 0, "the median of no values");
    if n % 2 == 1 { values[n / 2] } else { (values[n / 2 - 1] + values[n / 2]) / 2.0 }
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_median_of_an_even_count_is_the_mean_of_the_middle_pair() {
        assert_eq!(super::median(&mut [3.0, 1.0, 2.0]), 2.0);
        assert_eq!(super::median(&mut [4.0, 1.0, 3.0, 2.0]), 2.5);
    }
}
