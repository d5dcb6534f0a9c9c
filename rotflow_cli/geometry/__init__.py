"""Pure-numpy geometry core: contours, frames, correspondence, flows, rasterisation.

Nothing in this package reads or writes files or imports SimpleITK, pydicom or click.
In-plane points are arrays of shape ``(K, 2)`` holding ``(x, y)`` in millimetres,
where ``x`` runs along image columns and ``y`` along image rows; pixel-space
contours from :mod:`.contours` are ``(row, col)`` as in scikit-image.
"""
