//! The replay buffer: a fixed-capacity ring of transitions
//! `(s, a, r, s', mask(s'), terminal)`, sampled uniformly.
//!
//! `mask(s')` is the safety filter's mask at the next state: the target's
//! max (DQN) or argmax (Double DQN) runs over the actions the controller may
//! actually fly there.
//!
//! A training checkpoint saves the buffer ([`ReplayBuffer::save`]), so that
//! a resumed run samples from the same transitions as an uninterrupted one:
//! zstd over the filled rows, little-endian, after a header of magic,
//! capacity, length and write position.

use anyhow::{bail, Context, Result};
use firmware_core::action::ACTION_COUNT;
use firmware_core::observe::OBSERVATION_LEN;
use firmware_core::safety::ActionMask;
use rand::Rng;
use std::io::Read;
use std::path::Path;

/// The largest buffer (transitions); one takes 4.7 kB.
pub const MAX_CAPACITY: usize = 1_000_000;

/// First bytes of a saved buffer (format 1).
const MAGIC: &[u8; 8] = b"TFRB\0\0\0\x01";

/// Penalty added to the Q-value of a masked action before a max or argmax.
pub const MASKED_Q: f32 = -1.0e9;

/// A sampled batch, flattened row-major for tensors.
#[derive(Clone, Debug, Default)]
pub struct Batch {
    /// `(B, OBSERVATION_LEN)`.
    pub observations: Vec<f32>,
    /// `(B,)` action indices.
    pub actions: Vec<u32>,
    /// `(B,)` scaled rewards.
    pub rewards: Vec<f32>,
    /// `(B, OBSERVATION_LEN)`.
    pub next_observations: Vec<f32>,
    /// `(B, ACTION_COUNT)`: 0 for an allowed action, `MASKED_Q` otherwise.
    pub next_mask: Vec<f32>,
    /// `(B,)`: 1 where the episode ended for good (no bootstrap).
    pub terminal: Vec<f32>,
}

/// The ring buffer.
#[derive(Clone, Debug)]
pub struct ReplayBuffer {
    capacity: usize,
    len: usize,
    next: usize,
    observations: Vec<f32>,
    next_observations: Vec<f32>,
    actions: Vec<u32>,
    rewards: Vec<f32>,
    next_mask: Vec<f32>,
    terminal: Vec<f32>,
}

impl ReplayBuffer {
    /// An empty buffer of `capacity` transitions, at least 1 and at most
    /// [`MAX_CAPACITY`] (memory is taken up front).
    pub fn new(capacity: usize) -> Self {
        let capacity = capacity.clamp(1, MAX_CAPACITY);
        Self {
            capacity,
            len: 0,
            next: 0,
            observations: vec![0.0; capacity * OBSERVATION_LEN],
            next_observations: vec![0.0; capacity * OBSERVATION_LEN],
            actions: vec![0; capacity],
            rewards: vec![0.0; capacity],
            next_mask: vec![0.0; capacity * ACTION_COUNT],
            terminal: vec![0.0; capacity],
        }
    }

    /// Transitions held.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether empty.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Adds a transition, overwriting the oldest when full.
    pub fn push(
        &mut self,
        observation: &[f32; OBSERVATION_LEN],
        action: usize,
        reward: f32,
        next_observation: &[f32; OBSERVATION_LEN],
        next_mask: ActionMask,
        terminal: bool,
    ) {
        let i = self.next;
        let row = i * OBSERVATION_LEN..(i + 1) * OBSERVATION_LEN;
        self.observations[row.clone()].copy_from_slice(observation);
        self.next_observations[row].copy_from_slice(next_observation);
        self.actions[i] = action as u32;
        self.rewards[i] = reward;
        for (k, slot) in self.next_mask[i * ACTION_COUNT..(i + 1) * ACTION_COUNT]
            .iter_mut()
            .enumerate()
        {
            let allowed =
                firmware_core::action::Action::from_index(k).is_some_and(|a| next_mask.allows(a));
            *slot = if allowed { 0.0 } else { MASKED_Q };
        }
        self.terminal[i] = if terminal { 1.0 } else { 0.0 };
        self.next = (i + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
    }

    /// `size` transitions drawn uniformly with replacement.
    pub fn sample(&self, size: usize, rng: &mut impl Rng, batch: &mut Batch) {
        batch.observations.clear();
        batch.next_observations.clear();
        batch.actions.clear();
        batch.rewards.clear();
        batch.next_mask.clear();
        batch.terminal.clear();
        if self.len == 0 {
            return;
        }
        for _ in 0..size {
            let i = rng.random_range(0..self.len);
            let row = i * OBSERVATION_LEN..(i + 1) * OBSERVATION_LEN;
            batch
                .observations
                .extend_from_slice(&self.observations[row.clone()]);
            batch
                .next_observations
                .extend_from_slice(&self.next_observations[row]);
            batch.actions.push(self.actions[i]);
            batch.rewards.push(self.rewards[i]);
            batch
                .next_mask
                .extend_from_slice(&self.next_mask[i * ACTION_COUNT..(i + 1) * ACTION_COUNT]);
            batch.terminal.push(self.terminal[i]);
        }
    }
}

impl ReplayBuffer {
    /// Writes the buffer to `path` (atomically).
    pub fn save(&self, path: &Path) -> Result<()> {
        let rows = self.len;
        let floats = |v: &[f32], width: usize| -> Vec<u8> {
            v[..rows * width]
                .iter()
                .flat_map(|x| x.to_le_bytes())
                .collect()
        };
        let mut raw = Vec::new();
        raw.extend_from_slice(MAGIC);
        for n in [self.capacity, self.len, self.next] {
            raw.extend_from_slice(&(n as u64).to_le_bytes());
        }
        raw.extend(floats(&self.observations, OBSERVATION_LEN));
        raw.extend(floats(&self.next_observations, OBSERVATION_LEN));
        raw.extend(self.actions[..rows].iter().flat_map(|a| a.to_le_bytes()));
        raw.extend(floats(&self.rewards, 1));
        raw.extend(floats(&self.next_mask, ACTION_COUNT));
        raw.extend(floats(&self.terminal, 1));
        let packed = ruzstd::encoding::compress_to_vec(
            raw.as_slice(),
            ruzstd::encoding::CompressionLevel::Fastest,
        );
        crate::output::write_atomic(path, |w| Ok(w.write_all(&packed)?))
    }

    /// Reads a buffer written by [`ReplayBuffer::save`].
    pub fn load(path: &Path) -> Result<Self> {
        let context = || format!("cannot read replay buffer {}", path.display());
        let file = std::fs::File::open(path).with_context(context)?;
        let mut reader = std::io::BufReader::new(file);
        let mut decoder =
            ruzstd::decoding::StreamingDecoder::new(&mut reader).with_context(context)?;
        let mut raw = Vec::new();
        decoder.read_to_end(&mut raw).with_context(context)?;
        let mut bytes = Bytes {
            rest: raw.as_slice(),
            path,
        };
        if bytes.take(MAGIC.len())? != MAGIC {
            bail!("{}: not a replay buffer of format 1", path.display());
        }
        let (capacity, len, next) = (bytes.word()?, bytes.word()?, bytes.word()?);
        let row_bytes = 4 * (2 * OBSERVATION_LEN + ACTION_COUNT + 3);
        if capacity == 0
            || capacity > MAX_CAPACITY
            || len > capacity
            || next >= capacity
            || (len < capacity && next != len)
            || bytes.rest.len() != len * row_bytes
        {
            bail!(
                "{}: inconsistent header (capacity {capacity}, length {len}, next {next}) \
                 or size ({} bytes of rows)",
                path.display(),
                bytes.rest.len()
            );
        }
        let mut buffer = Self::new(capacity);
        buffer.len = len;
        buffer.next = next;
        bytes.floats(&mut buffer.observations[..len * OBSERVATION_LEN])?;
        bytes.floats(&mut buffer.next_observations[..len * OBSERVATION_LEN])?;
        for (action, b) in buffer.actions[..len]
            .iter_mut()
            .zip(bytes.take(len * 4)?.chunks_exact(4))
        {
            *action = u32::from_le_bytes(b.try_into()?);
        }
        bytes.floats(&mut buffer.rewards[..len])?;
        bytes.floats(&mut buffer.next_mask[..len * ACTION_COUNT])?;
        bytes.floats(&mut buffer.terminal[..len])?;
        if !bytes.rest.is_empty() {
            bail!(
                "{}: {} bytes after the last row",
                path.display(),
                bytes.rest.len()
            );
        }
        Ok(buffer)
    }
}

/// A saved buffer being read.
struct Bytes<'a> {
    rest: &'a [u8],
    path: &'a Path,
}

impl<'a> Bytes<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8]> {
        if self.rest.len() < n {
            bail!("{}: truncated", self.path.display());
        }
        let (head, tail) = self.rest.split_at(n);
        self.rest = tail;
        Ok(head)
    }

    fn word(&mut self) -> Result<usize> {
        let bytes: [u8; 8] = self.take(8)?.try_into()?;
        Ok(usize::try_from(u64::from_le_bytes(bytes))?)
    }

    fn floats(&mut self, dst: &mut [f32]) -> Result<()> {
        let bytes = self.take(dst.len() * 4)?;
        for (d, b) in dst.iter_mut().zip(bytes.chunks_exact(4)) {
            *d = f32::from_le_bytes(b.try_into()?);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use firmware_core::action::Action;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn obs(v: f32) -> [f32; OBSERVATION_LEN] {
        [v; OBSERVATION_LEN]
    }

    #[test]
    fn wraps_around_overwriting_the_oldest() {
        let mut buffer = ReplayBuffer::new(3);
        for k in 0..5 {
            buffer.push(
                &obs(k as f32),
                k % 6,
                k as f32,
                &obs(k as f32 + 0.5),
                ActionMask::ALL,
                false,
            );
        }
        assert_eq!(buffer.len(), 3);
        let mut batch = Batch::default();
        buffer.sample(300, &mut ChaCha8Rng::seed_from_u64(0), &mut batch);
        let mut seen: Vec<f32> = batch.rewards.clone();
        seen.sort_by(f32::total_cmp);
        seen.dedup();
        assert_eq!(seen, vec![2.0, 3.0, 4.0], "0 and 1 were overwritten");
        for (b, r) in batch.rewards.iter().enumerate() {
            assert_eq!(batch.observations[b * OBSERVATION_LEN], *r);
            assert_eq!(batch.next_observations[b * OBSERVATION_LEN], *r + 0.5);
            assert_eq!(batch.actions[b], *r as u32 % 6);
        }
    }

    #[test]
    fn a_saved_buffer_samples_like_the_original() {
        let path = std::env::temp_dir().join(format!("replay-{}.zst", std::process::id()));
        for pushes in [2, 5] {
            let mut buffer = ReplayBuffer::new(3);
            for k in 0..pushes {
                let mask = ActionMask::NONE.with(Action::Up);
                buffer.push(&obs(k as f32), k % 6, -(k as f32), &obs(0.5), mask, k == 1);
            }
            buffer.save(&path).unwrap();
            let loaded = ReplayBuffer::load(&path).unwrap();
            let (mut a, mut b) = (Batch::default(), Batch::default());
            buffer.sample(50, &mut ChaCha8Rng::seed_from_u64(1), &mut a);
            loaded.sample(50, &mut ChaCha8Rng::seed_from_u64(1), &mut b);
            assert_eq!(format!("{a:?}"), format!("{b:?}"));
            assert_eq!((loaded.len, loaded.next), (buffer.len, buffer.next));
        }
        std::fs::write(&path, b"not zstd").unwrap();
        assert!(ReplayBuffer::load(&path).is_err());
        let _ = std::fs::remove_file(&path);
    }

    #[test]
    fn masks_become_q_penalties() {
        let mut buffer = ReplayBuffer::new(2);
        let mask = ActionMask::NONE.with(Action::East).with(Action::Up);
        buffer.push(&obs(0.0), 1, 0.0, &obs(0.0), mask, true);
        let mut batch = Batch::default();
        buffer.sample(1, &mut ChaCha8Rng::seed_from_u64(0), &mut batch);
        assert_eq!(
            batch.next_mask,
            vec![MASKED_Q, MASKED_Q, MASKED_Q, 0.0, 0.0, MASKED_Q]
        );
        assert_eq!(batch.terminal, vec![1.0]);
    }
}
