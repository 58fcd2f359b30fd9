//! Mutational fuzzing of the Rust readers (URDF, policy file) on stable Rust: valid inputs,
//! mutated (bit flips, truncations, inserted and duplicated runs), must parse or return the
//! typed error with a message; a panic fails. A few thousand cases here; for a longer run:
//! `NGF_RT_FUZZ_CASES=100000 cargo test --release -p fabric-core --test fuzz`.

mod common;

use std::panic::{catch_unwind, AssertUnwindSafe};

use fabric_core::{Model, Policy};

fn cases() -> usize {
    std::env::var("NGF_RT_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1500)
}

/// xorshift64*: a deterministic mutation source without a dependency.
struct Gen(u64);

impl Gen {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

fn mutate(data: &[u8], g: &mut Gen) -> Vec<u8> {
    let mut b = data.to_vec();
    for _ in 0..1 + g.below(4) {
        let pos = g.below(b.len() + 1);
        match g.below(5) {
            0 if !b.is_empty() => {
                let i = pos.min(b.len() - 1);
                b[i] ^= 1 << g.below(8);
            }
            1 => b.truncate(pos),
            2 => {
                let ins: Vec<u8> = (0..1 + g.below(16)).map(|_| g.next() as u8).collect();
                b.splice(pos..pos, ins);
            }
            3 if !b.is_empty() => {
                let n = 1 + g.below(64.min(b.len()));
                let start = g.below(b.len() - n + 1);
                let run = b[start..start + n].to_vec();
                b.splice(pos..pos, run);
            }
            _ if !b.is_empty() => {
                let end = (pos + 4).min(b.len());
                let pat = [b"\xff\xff\xff\x7f", b"9999", b"\x00\x00\x00\x10"][g.below(3)];
                b[pos.min(end)..end].copy_from_slice(&pat[..end - pos.min(end)]);
            }
            _ => {}
        }
    }
    b
}

#[test]
fn mutated_urdfs_parse_or_error() {
    let text = std::fs::read(common::KUKA_ALLEGRO).unwrap();
    let mut g = Gen(0x9E37_79B9_7F4A_7C15);
    for i in 0..cases() {
        let case = mutate(&text, &mut g);
        let Ok(s) = std::str::from_utf8(&case) else {
            continue; // the file reader refuses non-UTF-8 before parsing (a tested error)
        };
        match catch_unwind(AssertUnwindSafe(|| Model::from_urdf_str(s))) {
            Ok(Ok(_)) => {}
            Ok(Err(e)) => assert!(!e.to_string().is_empty(), "case {i}: empty message"),
            Err(_) => panic!("case {i}: the URDF reader panicked"),
        }
    }
}

#[test]
fn mutated_policy_files_load_or_error() {
    let model = common::kuka_allegro();
    let mut g = Gen(0xD1B5_4A32_D192_ED03);
    for kind in ["ngf", "rmp", "nn"] {
        let bytes = common::random_policy(&model, kind, &[8, 4], 3, 1.0);
        for i in 0..cases() / 3 {
            let case = mutate(&bytes, &mut g);
            match catch_unwind(AssertUnwindSafe(|| Policy::from_bytes(&case, &model, None))) {
                Ok(Ok(p)) => {
                    // a file that loads must evaluate without panicking either
                    let mut d = p.data();
                    let r = catch_unwind(AssertUnwindSafe(|| {
                        p.acceleration(&mut d, &[0.1; 23], &[0.1; 23], &[0.0; 14])
                    }));
                    assert!(r.is_ok(), "{kind} case {i}: evaluation panicked");
                }
                Ok(Err(e)) => assert!(!e.to_string().is_empty()),
                Err(_) => panic!("{kind} case {i}: the policy reader panicked"),
            }
        }
    }
}
