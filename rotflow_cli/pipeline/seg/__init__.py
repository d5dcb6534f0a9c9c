"""DICOM SEG files through the pipeline: fill (:mod:`.fill`, through the label engine) and
convert (:mod:`.convert`, to and from label maps, masks and RTSTRUCTs)."""
