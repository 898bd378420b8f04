//! Direct calls in Thumb-2 code: where a function's `BL` and `B.W`
//! instructions (calls and tail calls) lead, read from an image's bytes.
//! The size report follows them from the controller's functions to the
//! runtime routines only it needs (memory copies, integer division,
//! floating-point helpers), so those count as the controller's code.
//!
//! Calls through a register (trait objects, function pointers) are not
//! followed; a literal pool word that happens to decode as a branch may add
//! a target, which counts only if it is a function's first instruction.

/// The targets of the `BL` and `B.W` (encoding T4) instructions in `code`,
/// whose first byte is at address `base`, in the order they appear.
pub fn branch_targets(code: &[u8], base: u64) -> Vec<u64> {
    let halfword = |i: usize| code.get(i..i + 2).map(|b| u16::from_le_bytes([b[0], b[1]]));
    let mut targets = Vec::new();
    let mut i = 0;
    while let Some(first) = halfword(i) {
        // A 32-bit instruction starts with 0b11101, 0b11110 or 0b11111.
        if first >> 11 < 0b11101 {
            i += 2;
            continue;
        }
        if let Some(target) =
            halfword(i + 2).and_then(|second| branch(first, second, base + i as u64))
        {
            targets.push(target);
        }
        i += 4;
    }
    targets
}

/// Where the 32-bit instruction `first`, `second` at `at` branches, if it
/// is a `BL` or an unconditional `B.W` (ARMv7-M ARM, A7.7.12 and A7.7.18).
fn branch(first: u16, second: u16, at: u64) -> Option<u64> {
    let is_bl = second & 0xD000 == 0xD000;
    let is_b_w = second & 0xD000 == 0x9000;
    if first >> 11 != 0b11110 || !(is_bl || is_b_w) {
        return None;
    }
    let s = u32::from(first >> 10) & 1;
    let imm10 = u32::from(first) & 0x3FF;
    let j1 = u32::from(second >> 13) & 1;
    let j2 = u32::from(second >> 11) & 1;
    let imm11 = u32::from(second) & 0x7FF;
    let i1 = !(j1 ^ s) & 1;
    let i2 = !(j2 ^ s) & 1;
    let imm = (s << 24) | (i1 << 23) | (i2 << 22) | (imm10 << 12) | (imm11 << 1);
    // Sign-extend the 25-bit offset.
    let offset = ((imm << 7) as i32) >> 7;
    // The offset is from the instruction's address + 4.
    Some((at as i64 + 4 + i64::from(offset)) as u64)
}

/// The BL or B.W from `at` to `target` (the encoder of the same manual),
/// for tests that lay out code.
#[cfg(test)]
pub fn encode(at: u64, target: u64, link: bool) -> [u8; 4] {
    let offset = (target as i64 - (at as i64 + 4)) as u32;
    let s = (offset >> 24) & 1;
    let i1 = (offset >> 23) & 1;
    let i2 = (offset >> 22) & 1;
    let j1 = (!(i1 ^ s)) & 1;
    let j2 = (!(i2 ^ s)) & 1;
    let first = 0xF000 | (s << 10) | ((offset >> 12) & 0x3FF);
    let kind = if link { 0xD000 } else { 0x9000 };
    let second = kind | (j1 << 13) | (j2 << 11) | ((offset >> 1) & 0x7FF);
    let [a, b] = (first as u16).to_le_bytes();
    let [c, d] = (second as u16).to_le_bytes();
    [a, b, c, d]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn calls_and_tail_calls_are_found_forwards_and_backwards() {
        // `bl 0x8007724` at 0x8001c50, as llvm-objdump prints it in the
        // decision-loop image; then a 16-bit `push`, and a backward `b.w`.
        let base = 0x0800_1c50;
        let mut code = encode(base, 0x0800_7724, true).to_vec();
        code.extend([0x70, 0xB5]);
        code.extend(encode(base + 6, 0x0800_0100, false));
        assert_eq!(branch_targets(&code, base), [0x0800_7724, 0x0800_0100]);
    }

    #[test]
    fn other_wide_instructions_are_no_branches() {
        // `sub.w sp, sp, #4992` (f5ad 5d9c) and `bl`'s conditional cousin
        // `b<c>.w` (encoding T3: bit 12 clear, bit 14 clear).
        let code = [0xAD, 0xF5, 0x9C, 0x5D, 0x00, 0xF0, 0x00, 0x80];
        assert!(branch_targets(&code, 0x0800_0000).is_empty());
    }

    #[test]
    fn the_decoder_inverts_the_encoder() {
        for (at, target) in [
            (0x0800_0000u64, 0x0800_0004u64),
            (0x0801_0000, 0x0800_0000),
            (0x0800_2002, 0x08ff_fffe),
        ] {
            for link in [true, false] {
                assert_eq!(branch_targets(&encode(at, target, link), at), [target]);
            }
        }
    }
}
