"""The SEG floor: highdicom's own share of ``rotflow fill SEG --ct``, with nothing of rotflow.

Imports highdicom, reads the input SEG and its volume (as the fill does), reads the CT
headers (completing the UIDs this anonymised series keeps in its file meta only), and
writes the fill's result (``labels.npy``: segment numbers on the CT grid, slices in the
CT's order along its normal) as a BINARY SEG of the same segments on the CT, each frame
referencing its CT slice. The fill itself is left out, so a SEG fill cannot
take less than this plus the engine's time.

    python benchmarks/seg_floor.py IN.dcm labels.npy CT_DIR OUT.dcm [--no-gc]

``--no-gc``: with Python's cyclic garbage collector off throughout (rotflow pauses it
while highdicom reads and writes: see ``rotflow_cli/io/seg.py``).
"""

import gc
import sys
from pathlib import Path

if "--no-gc" in sys.argv:
    gc.disable()

import highdicom as hd  # noqa: E402
import numpy as np  # noqa: E402
import pydicom  # noqa: E402

seg_path, labels_path, ct_dir, out_path = sys.argv[1:5]
seg = hd.seg.segread(seg_path)
seg.get_volume(combine_segments=True, skip_overlap_checks=True, dtype=np.uint16)
labels = np.load(labels_path)
ct = [pydicom.dcmread(p, stop_before_pixels=True) for p in sorted(Path(ct_dir).iterdir())]
orientation = np.array(ct[0].ImageOrientationPatient, float)
normal = np.cross(orientation[:3], orientation[3:])
ct.sort(key=lambda ds: float(np.dot(np.array(ds.ImagePositionPatient, float), normal)))
study, series = hd.UID(), hd.UID()
for ds in ct:  # this anonymised CT has its UIDs in the file meta only, and no patient/study IDs
    ds.SOPClassUID = ds.get("SOPClassUID") or ds.file_meta.MediaStorageSOPClassUID
    ds.SOPInstanceUID = ds.get("SOPInstanceUID") or ds.file_meta.MediaStorageSOPInstanceUID
    ds.StudyInstanceUID = ds.get("StudyInstanceUID") or study
    ds.SeriesInstanceUID = ds.get("SeriesInstanceUID") or series
    for kw in ("PatientID", "PatientName", "PatientBirthDate", "PatientSex", "AccessionNumber", "StudyID",
               "StudyDate", "StudyTime", "ReferringPhysicianName"):
        if kw not in ds:
            setattr(ds, kw, "")
out = hd.seg.Segmentation(
    ct, labels.astype(np.uint8), "BINARY", [seg.get_segment_description(n) for n in seg.segment_numbers],
    hd.UID(), 1, hd.UID(), 1, "floor", "floor", "1", "0",
)
out.save_as(out_path, enforce_file_format=True)
