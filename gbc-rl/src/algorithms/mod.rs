//! Learning algorithms: PPO, the auxiliary losses added to its update (symmetry; DAgger's
//! imitation term lives with its teacher in `modules::dagger`; cloning towards the reference
//! action; the masked policy distilled from the referenced one) and the AMP discriminator.

pub mod amp;
pub mod masked_distill;
pub mod ppo;
pub mod reference_bc;
pub mod symmetry;

pub use amp::{Amp, AmpConfig, AmpLoss};
pub use masked_distill::{MaskedDistill, MaskedDistillConfig};
pub use ppo::{AuxiliaryLoss, Ppo, PpoConfig, Schedule, UpdateStats};
pub use reference_bc::{ReferenceBc, ReferenceBcConfig};
pub use symmetry::SymmetryLoss;
