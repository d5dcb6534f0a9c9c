"""One table of numeric tolerances and tuning constants for the whole package."""

#: Contour resampling: target spacing of resampled points, in pixels of the finest
#: in-plane spacing, and the bounds of the point count of one contour.
RESAMPLE_STEP_PX = 0.5
RESAMPLE_MIN_POINTS = 48
RESAMPLE_MAX_POINTS = 1024

#: Gaussian smoothing of resampled contour coordinates before taking tangents,
#: in millimetres of arc length (at least one resampling step).
TANGENT_SMOOTH_MM = 1.5

#: Cyclic-shift search: weight of the rotation penalty (1 - cos(phi)) against the
#: normalised Procrustes residual, so that a roundish shape is not spun around.
#: Measured (k = 3, 5): 0.02 let near-circular real targets flip by ~170 degrees;
#: 0.3 gained +0.004..+0.008 mean Dice on synthetic and +0.005 on real cases, and the
#: 60-degree twists of the synthetic suite are still found.
ROTATION_PENALTY = 0.3

#: Dynamic-programming correspondence: weight of the tangent-angle term against the
#: squared distance (in units of the mean contour radius squared).
DP_TANGENT_WEIGHT = 0.1

#: Component matching between two drawn slices: two components that do not overlap
#: are matched when their centroids are at most this many times the sum of their
#: equivalent radii apart.
MATCH_DISTANCE_FACTOR = 4.0

#: Contours enclosing less than this area (pixels) are dropped as marching-squares noise.
MIN_CONTOUR_AREA_PX = 0.25

#: Per-point rotation angles of a contour pair are smoothed along the contour over this
#: arc length (mm); measured: +0.0006 to +0.0012 mean Dice against no smoothing.
THETA_SMOOTH_MM = 3.0
