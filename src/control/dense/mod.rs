//! Dense fast path for the condensed LTV-MPC QP: a Mehrotra predictor–corrector
//! interior-point method on preallocated nalgebra storage (`ipm`), the row-compressed
//! constraint matrix and Cholesky kernels it runs on (`rows`), the condensed MPC's A applied
//! by its structure (`structured`), and the bridge from the
//! condensed QP's CSC buffers with the shifted warm start (`fast`). Clarabel stays the
//! reference and the fallback: `LtvMpc` re-solves with Clarabel whenever this path reports
//! anything but [`IpmStatus::Optimal`].

mod fast;
mod ipm;
mod rows;
mod structured;

pub(crate) use fast::FastPath;
pub use fast::WarmStart;
pub use ipm::{DenseIpm, DenseQp, IpmInfo, IpmSettings, IpmStatus, Start};
pub use rows::{Constraints, RowMatrix, cholesky_in_place, cholesky_solve};
pub use structured::CondensedRows;

#[cfg(test)]
mod tests;
