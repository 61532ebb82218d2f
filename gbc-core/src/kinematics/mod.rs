//! Forward kinematics from one tree in two forms: batched f32 on the CPU ([`fk`]) and batched
//! tch with autograd ([`fk_tch`]).

pub mod fk;
pub mod fk_tch;
