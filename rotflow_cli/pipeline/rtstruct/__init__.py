"""RTSTRUCT files through the pipeline: fill (:mod:`.fill`, in contour space) and convert
(:mod:`.convert`, to and from masks on a CT grid)."""
