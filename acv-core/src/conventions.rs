//! The conventions of ACVISION, written down once. Every other module and the host tool follow
//! this page; nothing else restates it.
//!
//! ## Units
//! - Lengths in the artefact and camera frames are **millimetres** (`_mm`).
//! - Image coordinates are **pixels** (`_px`). Angles are **radians** inside the code (`_rad`);
//!   reports convert to arc-seconds (`_arcsec`) and micrometres (`_um`) at the edge only, with
//!   [`ARCSEC_PER_RAD`] and [`UM_PER_MM`].
//! - Noise levels are standard uncertainties (one sigma, `sigma_…`). Expanded uncertainties are
//!   named `U` and always state their coverage factor (`U_k2`).
//!
//! ## Pixels (OpenCV's convention)
//! The **centre** of the top-left pixel is `(0, 0)`; `u` grows to the right, `v` grows down.
//! A pixel therefore covers `[u - 0.5, u + 0.5) × [v - 0.5, v + 0.5)`.
//!
//! ## Camera frame
//! Origin at the projection centre, `x` right, `y` down, `z` forward along the optical axis
//! (right-handed). Projection of `X_c = (x, y, z)`, `z > 0`:
//! `u = fx · x_d + cx`, `v = fy · y_d + cy`, where `(x_d, y_d)` is the Brown–Conrady distortion
//! of `(x / z, y / z)` exactly as OpenCV defines it (see [`crate::camera`]).
//!
//! ## Artefact frame and pose
//! The artefact frame carries the calibrated reference points `X_a` and the mirror normal `m_a`.
//! A pose maps artefact to camera coordinates: **`X_c = R · X_a + t`**, with `t` (mm) the artefact
//! origin seen from the camera. Poses compose right to left like the matrices they are.
//!
//! For a chessboard artefact the frame is pinned so that tools agree: squares `(p, q)` counted
//! from 0 along `cols` and `rows`, square `(0, 0)` black, inner corner `(i, j)` between squares
//! `(i, j)` and `(i + 1, j + 1)`, `x` along increasing `i`, `y` along increasing `j`,
//! `z = x × y` pointing into the board (away from the printed face, which faces the camera),
//! origin at the centre of the inner-corner grid. A mirror parallel to the board has
//! `m_a = (0, 0, -1)`: it points out of the mirror, towards the camera.
//!
//! ## Rotations
//! - Rotation vectors `w` (axis × angle, rad) map to matrices by the exponential map
//!   ([`crate::rotation::exp_so3`]).
//! - **Small rotations in covariances** are left perturbations `R' = exp([δ]×) · R`: `δ` is a
//!   rotation about the axes of the frame the rotation maps *into*.
//! - **Euler angles for reports**: `R = Rz(rz) · Ry(ry) · Rx(rx)` — first about `x`, then `y`,
//!   then `z`, all about fixed axes (roll–pitch–yaw). See [`crate::rotation::euler_xyz`].
//!
//! ## The two reporting frames of a pose uncertainty
//! - **Frame A** (instrument view): the artefact origin `t` in the camera frame and small rotations
//!   `δ` of the artefact about the **camera** axes. Order `tx, ty, tz, rx, ry, rz`.
//! - **Frame B** (photogrammetric exterior orientation): the camera centre `C = -Rᵀ t` in the
//!   **artefact** frame and small rotations `ω` of the camera about the **artefact** axes
//!   (`Rᵀ' = exp([ω]×) · Rᵀ`, so `ω = -Rᵀ δ`). Same order and key names. This is where the
//!   classic Tx–Ry and Ty–Rx correlations of space resection show.
//!
//! ## Autocollimation
//! The autocollimation channel's own frame is the camera frame unless a boresight rotation is
//! configured. Its beam leaves along `+z`; a mirror square to the beam has the normal
//! `(0, 0, -1)` and returns the spot to the zero position `(x0, y0)`. The tilts are
//! `theta = atan2(-n_x, -n_z)` (≈ `dx / (2 f)`, a rotation of the mirror about camera `+y`)
//! and `psi = atan2(-n_y, -n_z)` (≈ `dy / (2 f)`, a rotation about camera `-x`); see
//! [`crate::autocollimation`].

/// Arc-seconds per radian (`180 · 3600 / π`).
pub const ARCSEC_PER_RAD: f64 = 206_264.806_247_096_36;
/// Micrometres per millimetre.
pub const UM_PER_MM: f64 = 1000.0;
