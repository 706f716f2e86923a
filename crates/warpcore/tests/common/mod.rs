//! Helpers shared by the integration tests: small deterministic inputs.
#![allow(dead_code)]

use warpcore::View;

mod inputs;
pub use inputs::{k_for, noise};

pub const EYE4: [f32; 16] = [1., 0., 0., 0., 0., 1., 0., 0., 0., 0., 1., 0., 0., 0., 0., 1.];

pub fn view<'a>(data: &'a [f32], shape: &'a [usize]) -> View<'a> {
    View::new("test", data, shape).expect("test arrays are consistent")
}
