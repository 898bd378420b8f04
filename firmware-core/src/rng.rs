//! The controller's random stream: ChaCha8 (Bernstein's ChaCha with 8
//! rounds, RFC 8439's block function), one 64-byte block at a time.
//!
//! **Why not `rand_chacha`.** Its generator is the stream this module
//! yields — the same seed gives the same `u32`s, checked against it in the
//! tests — but it computes four blocks at once through `ppv-lite86`'s wide
//! vectors, which on the Cortex-M4 compile to 3.7 KB of flash and a 256-byte
//! buffer. The controller draws one or two words a step; one block at a time
//! fits in a few hundred bytes and a 64-byte buffer. Seeding is
//! `rand_core`'s own ([`SeedableRng::seed_from_u64`]'s PCG expansion of the
//! seed into a key), so a seed means what it meant with `rand_chacha`.
//!
//! **Layout** of the 16-word state (`rand_chacha`'s): the four constants,
//! the 256-bit key, a 64-bit block counter from 0 (words 12–13), a 64-bit
//! stream number, here always 0 (words 14–15).

use rand_core::{RngCore, SeedableRng};

/// Words of a ChaCha block.
const BLOCK_WORDS: usize = 16;
/// Double rounds of ChaCha8.
const DOUBLE_ROUNDS: usize = 4;
/// "expand 32-byte k".
const CONSTANTS: [u32; 4] = [0x6170_7865, 0x3320_646e, 0x7962_2d32, 0x6b20_6574];

/// A ChaCha8 generator with the stream of `rand_chacha::ChaCha8Rng`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ChaCha8 {
    key: [u32; 8],
    /// The next block's number.
    counter: u64,
    /// The current block's output.
    block: [u32; BLOCK_WORDS],
    /// Words of `block` already drawn (`BLOCK_WORDS`: none left).
    used: usize,
}

/// The eight quarter rounds of a double round (RFC 8439 §2.2): the four
/// columns, then the four diagonals, as the state's word indices.
static DOUBLE_ROUND: [[u8; 4]; 8] = [
    [0, 4, 8, 12],
    [1, 5, 9, 13],
    [2, 6, 10, 14],
    [3, 7, 11, 15],
    [0, 5, 10, 15],
    [1, 6, 11, 12],
    [2, 7, 8, 13],
    [3, 4, 9, 14],
];

/// One quarter round (RFC 8439 §2.1) on the words `[a, b, c, d]` of `x`
/// (every index of [`DOUBLE_ROUND`] is in the block, so no word is
/// missed). Out of line, and the loop over [`DOUBLE_ROUND`] kept rolled:
/// the controller draws a block every sixteen words, and the eight rounds
/// written out took 500 bytes of flash.
#[inline(never)]
fn quarter_round(x: &mut [u32; BLOCK_WORDS], indices: &[u8; 4]) {
    let word = |i: u8| x.get(usize::from(i)).copied().unwrap_or(0);
    let [mut a, mut b, mut c, mut d] = indices.map(word);
    a = a.wrapping_add(b);
    d = (d ^ a).rotate_left(16);
    c = c.wrapping_add(d);
    b = (b ^ c).rotate_left(12);
    a = a.wrapping_add(b);
    d = (d ^ a).rotate_left(8);
    c = c.wrapping_add(d);
    b = (b ^ c).rotate_left(7);
    for (i, value) in indices.iter().zip([a, b, c, d]) {
        if let Some(slot) = x.get_mut(usize::from(*i)) {
            *slot = value;
        }
    }
}

impl ChaCha8 {
    /// The block of number `counter` under `key`: four double rounds, then
    /// the input added word by word.
    fn block(key: &[u32; 8], counter: u64) -> [u32; BLOCK_WORDS] {
        let mut input = [0; BLOCK_WORDS];
        let (constants, rest) = input.split_at_mut(CONSTANTS.len());
        constants.copy_from_slice(&CONSTANTS);
        for (word, k) in rest.iter_mut().zip(key) {
            *word = *k;
        }
        input[12] = counter as u32;
        input[13] = (counter >> 32) as u32;
        let mut x = input;
        for _ in 0..DOUBLE_ROUNDS {
            for indices in &DOUBLE_ROUND {
                quarter_round(&mut x, indices);
            }
        }
        for (out, word) in x.iter_mut().zip(input) {
            *out = out.wrapping_add(word);
        }
        x
    }
}

impl SeedableRng for ChaCha8 {
    type Seed = [u8; 32];

    /// The key's eight words, little-endian, as `rand_chacha` reads them.
    fn from_seed(seed: [u8; 32]) -> Self {
        let mut key = [0u32; 8];
        for (word, bytes) in key.iter_mut().zip(seed.as_chunks::<4>().0) {
            *word = u32::from_le_bytes(*bytes);
        }
        Self {
            key,
            counter: 0,
            block: [0; BLOCK_WORDS],
            used: BLOCK_WORDS,
        }
    }
}

impl RngCore for ChaCha8 {
    fn next_u32(&mut self) -> u32 {
        if self.used >= BLOCK_WORDS {
            self.block = Self::block(&self.key, self.counter);
            self.counter = self.counter.wrapping_add(1);
            self.used = 0;
        }
        let word = self.block.get(self.used).copied().unwrap_or(0);
        self.used += 1;
        word
    }

    /// Two words, the first in the low half (as `rand_chacha`'s within a block).
    fn next_u64(&mut self) -> u64 {
        rand_core::impls::next_u64_via_u32(self)
    }

    fn fill_bytes(&mut self, dest: &mut [u8]) {
        rand_core::impls::fill_bytes_via_next(self, dest);
    }
}

#[cfg(test)]
mod tests {
    use super::{ChaCha8, RngCore, SeedableRng};
    use proptest::prelude::{any, prop_assert_eq, proptest};

    #[test]
    fn the_zero_key_gives_the_published_chacha8_keystream() {
        // ChaCha8 of the all-zero key, block 0 (the published ChaCha8
        // keystream test vector, Strombergson's draft, TC1).
        let mut rng = ChaCha8::from_seed([0; 32]);
        let first: [u32; 4] = core::array::from_fn(|_| rng.next_u32());
        let bytes: [[u8; 4]; 4] = first.map(u32::to_le_bytes);
        assert_eq!(
            bytes.as_flattened(),
            [
                0x3e, 0x00, 0xef, 0x2f, 0x89, 0x5f, 0x40, 0xd6, 0x7f, 0x5b, 0xb8, 0xe8, 0x1f, 0x09,
                0xa5, 0xa1
            ]
        );
    }

    proptest! {
        #[test]
        fn same_stream_as_rand_chacha(seed in any::<u64>(), skip in 0usize..40) {
            let mut ours = ChaCha8::seed_from_u64(seed);
            let mut theirs = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            for _ in 0..skip {
                prop_assert_eq!(ours.next_u32(), theirs.next_u32());
            }
            // Across several blocks and buffer refills.
            for _ in 0..200 {
                prop_assert_eq!(ours.next_u32(), theirs.next_u32());
            }
        }
    }
}
