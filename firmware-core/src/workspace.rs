//! The controller's working memory: one region for two uses. A step runs
//! either the Q-network (its activation [`Arena`]) or, while the target is
//! out of view, the recovery plan ([`PlanScratch`]), never both in one
//! step, so the two share the region and a device keeps the larger of the
//! two (7.6 KB on the M4) instead of their sum (15 KB).
//!
//! ## Guarantees
//!
//! - A use finds its memory as new when the other one held it last: the
//!   network's buffers zeroed, the plan's empty. Nothing passes from one
//!   use to the other.
//! - Both accessors return `Some`: the variant is set just before it is
//!   read. The `Option` keeps them total without `unsafe` (the caller's
//!   `None` branch is the fallback it has anyway).

use crate::qnet::Arena;
use crate::recovery::PlanScratch;

/// The shared memory (see the module note).
#[derive(Clone, Debug)]
pub struct Workspace {
    used: Use,
}

/// What the workspace holds now.
#[derive(Clone, Debug)]
enum Use {
    Network(Arena),
    Plan(PlanScratch),
}

impl Workspace {
    /// A zeroed network arena.
    pub const fn new() -> Self {
        Self {
            used: Use::Network(Arena::new()),
        }
    }

    /// The network's arena (zeroed if the plan used the memory last).
    pub fn network(&mut self) -> Option<&mut Arena> {
        if !matches!(self.used, Use::Network(_)) {
            self.used = Use::Network(Arena::new());
        }
        match &mut self.used {
            Use::Network(arena) => Some(arena),
            Use::Plan(_) => None,
        }
    }

    /// The plan's scratch (empty if the network used the memory last).
    pub fn plan(&mut self) -> Option<&mut PlanScratch> {
        if !matches!(self.used, Use::Plan(_)) {
            self.used = Use::Plan(PlanScratch::new());
        }
        match &mut self.used {
            Use::Plan(scratch) => Some(scratch),
            Use::Network(_) => None,
        }
    }
}

impl Default for Workspace {
    fn default() -> Self {
        Self::new()
    }
}

/// Bytes of the workspace.
pub const WORKSPACE_BYTES: usize = core::mem::size_of::<Workspace>();

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_use_finds_its_memory_as_new() {
        let mut w = Workspace::new();
        w.network().unwrap().input_mut().fill(1.0);
        assert!(w.plan().is_some());
        let arena = w.network().unwrap();
        assert!(arena.input_mut().iter().all(|v| *v == 0.0));
        // Kept while the same use asks again.
        arena.input_mut().fill(2.0);
        assert!(w.network().unwrap().input_mut().iter().all(|v| *v == 2.0));
    }
}
