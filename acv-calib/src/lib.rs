//! Offline characterisation of the ACVISION camera: its intrinsics and lens distortion from
//! views of a planar chessboard, with the uncertainty that the measurement's budget needs.
//!
//! The camera model is the core's ([`acv_core::camera::Intrinsics`]: pinhole plus
//! Brown–Conrady, OpenCV's formulas), so what this crate fits is exactly what `acv measure`
//! projects with; other formats are converters at the edge (the host tool writes OpenCV YAML
//! and the `[camera]` section of `system.toml`).
//!
//! The pipeline, one stage per module:
//! 1. [`zhang`] — a closed-form start: one plane-to-image homography per view, the focal lengths
//!    from Zhang's two constraints per view with the principal point at the image centre and no
//!    skew (the well-conditioned form of the start; the bundle frees the principal point), then
//!    each view's pose from its homography.
//! 2. [`bundle`] — one Levenberg–Marquardt bundle over the free intrinsics and every view's pose,
//!    weighted by each corner's standard uncertainty, with the core's analytic Jacobians. The
//!    normal equations have an arrow structure (each view's 6 pose parameters couple only to
//!    themselves and to the intrinsics), so each step eliminates the per-view 6×6 blocks and
//!    solves a Schur complement of at most 9×9: the cost is linear in the number of views.
//!    Outlying corners are rejected by a chi-square test on their normalised residual and
//!    reported one by one; a view left with too few corners is dropped and reported.
//! 3. [`uncertainty`] — the intrinsics' covariance (the inverse Schur complement, scaled by the
//!    residual variance), its correlation matrix, the projection-uncertainty map over the image
//!    at a working distance, and a split-half cross-validation that checks the covariance
//!    against what two independent calibrations actually disagree by.
//!
//! Beside the camera: [`autocollimator`] characterises the autocollimation channel against an
//! angle reference, and [`mirror`] estimates the mirror normal in the artefact frame and the
//! boresight between the channel and the camera from combined views (or the normal from a CMM).

pub mod autocollimator;
pub mod bundle;
pub mod mirror;
pub mod uncertainty;
pub mod view;
pub mod zhang;

pub use autocollimator::{
    AcCalibration, AcPoint, CHANNEL_PARAMETERS, CubicFit, calibrate_autocollimator, calibrate_autocollimator_cubic,
    validate_autocollimator,
};
pub use bundle::{BoardShape, Calibration, CornerRejection, Free, Options, RejectReason, ViewRejection, calibrate};
pub use mirror::{
    CmmInput, CmmNormal, MirrorCalibration, MirrorError, MirrorOptions, MirrorView, calibrate_mirror, mirror_from_cmm,
};
pub use uncertainty::{CrossValidation, UncertaintyMap, cross_validate, projection_uncertainty};
pub use view::View;

/// Why a calibration could not be made.
#[derive(Clone, Debug, PartialEq)]
pub enum CalibError {
    /// Fewer usable views than the free parameters need (at least 2 when the focal lengths are
    /// free, 3 for the principal point to be determined).
    TooFewViews {
        /// Views usable.
        usable: usize,
        /// Views needed.
        needed: usize,
    },
    /// A view's data is unusable (non-finite, fewer than 6 points, points not on the board
    /// plane, or mismatched lengths).
    BadView {
        /// Index of the view.
        view: usize,
        /// What is wrong with it.
        reason: &'static str,
    },
    /// The image size is zero or not finite.
    BadImageSize,
    /// The closed-form start failed: the views do not determine the focal length (all boards
    /// nearly fronto-parallel, or all parallel to each other).
    DegenerateStart,
    /// The bundle's normal equations are singular in the free parameters: the views cannot
    /// determine them (fix some, or add views with other tilts).
    Singular,
    /// The bundle did not converge within its iteration limit.
    NotConverged {
        /// Iterations run.
        iterations: usize,
    },
}

impl core::fmt::Display for CalibError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            CalibError::TooFewViews { usable, needed } => {
                write!(f, "too few usable views: {usable}, at least {needed} needed")
            }
            CalibError::BadView { view, reason } => write!(f, "view {view}: {reason}"),
            CalibError::BadImageSize => write!(f, "image size must be positive"),
            CalibError::DegenerateStart => write!(
                f,
                "the views do not determine the focal length (boards fronto-parallel or all parallel): add tilted views"
            ),
            CalibError::Singular => write!(
                f,
                "the views cannot determine the free parameters (singular normal equations): fix some or add views"
            ),
            CalibError::NotConverged { iterations } => {
                write!(f, "the bundle did not converge in {iterations} iterations")
            }
        }
    }
}

impl std::error::Error for CalibError {}
