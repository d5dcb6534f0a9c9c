"""One table of numeric tolerances and tuning constants for the whole package."""

#: |theta| below which the closed form of the flow is evaluated through its series
#: (np.sinc is exact there; this is only used by tests to decide "near zero").
THETA_SMALL = 1e-6

#: Contour resampling: target spacing of resampled points, in pixels of the finest
#: in-plane spacing, and the bounds of the point count of one contour.
RESAMPLE_STEP_PX = 0.5
RESAMPLE_MIN_POINTS = 48
RESAMPLE_MAX_POINTS = 1024

#: Gaussian smoothing of resampled contour coordinates before taking tangents,
#: in millimetres of arc length (at least one resampling step).
TANGENT_SMOOTH_MM = 1.5

#: Cyclic-shift search: weight of the rotation penalty (1 - cos(phi)) against the
#: normalised Procrustes residual, so that a symmetric shape is not spun around.
ROTATION_PENALTY = 0.02

#: Dynamic-programming correspondence: weight of the tangent-angle term against the
#: squared distance (in units of the mean contour radius squared).
DP_TANGENT_WEIGHT = 0.1

#: Component matching between two drawn slices: two components that do not overlap
#: are matched when their centroids are closer than this many times the sum of their
#: equivalent radii.
MATCH_DISTANCE_FACTOR = 4.0

#: Contours enclosing less than this area (pixels) are dropped as marching-squares noise.
MIN_CONTOUR_AREA_PX = 0.25
