//! Helpers shared by the integration tests.
#![allow(dead_code)]

use fabric_core::Model;

pub const KUKA_ALLEGRO: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../urdf/kuka_allegro.urdf");

pub fn kuka_allegro() -> Model {
    Model::from_urdf_file(KUKA_ALLEGRO).expect("the bundled URDF loads")
}

/// A small deterministic generator (splitmix64), so tests need no rand crate.
pub struct Rng(pub u64);

impl Rng {
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        lo + (hi - lo) * ((z >> 11) as f64 / (1u64 << 53) as f64)
    }

    pub fn vec(&mut self, n: usize, lo: f64, hi: f64) -> Vec<f64> {
        (0..n).map(|_| self.uniform(lo, hi)).collect()
    }
}
