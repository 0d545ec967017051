//! One view of the calibration board: the board points and where the detector found them.

use crate::CalibError;

/// One view of a planar board: its points in the board frame (mm, on the plane `z = 0`) and
/// their detected pixels with each corner's standard uncertainty (px, per coordinate), as the
/// chessboard detector reports them. The detector's sigma becomes the corner's weight, so a
/// blurred or flagged corner counts for what it is worth.
#[derive(Clone, Debug, PartialEq)]
pub struct View {
    /// A name for reports (the image file).
    pub name: String,
    /// Board points, mm, `z = 0`.
    pub points_mm: Vec<[f64; 3]>,
    /// Detected pixels (OpenCV convention: the centre of the top-left pixel is `(0, 0)`).
    pub pixels: Vec<[f64; 2]>,
    /// Standard uncertainty of each pixel coordinate, px.
    pub sigma_px: Vec<f64>,
}

/// Fewest points a view must keep to determine its homography with redundancy.
pub const MIN_POINTS: usize = 6;

impl View {
    /// Check the view's data; `index` names it in the error.
    pub fn validate(&self, index: usize) -> Result<(), CalibError> {
        let bad = |reason| CalibError::BadView { view: index, reason };
        if self.points_mm.len() != self.pixels.len() || self.points_mm.len() != self.sigma_px.len() {
            return Err(bad("points, pixels and sigmas differ in length"));
        }
        if self.points_mm.len() < MIN_POINTS {
            return Err(bad("fewer than 6 points"));
        }
        for (p, (q, s)) in self.points_mm.iter().zip(self.pixels.iter().zip(&self.sigma_px)) {
            if !(p.iter().all(|v| v.is_finite()) && q.iter().all(|v| v.is_finite())) {
                return Err(bad("non-finite point or pixel"));
            }
            if p[2] != 0.0 {
                return Err(bad("board points must lie on the plane z = 0"));
            }
            if !(s.is_finite() && *s > 0.0) {
                return Err(bad("corner sigma must be positive and finite"));
            }
        }
        Ok(())
    }
}
