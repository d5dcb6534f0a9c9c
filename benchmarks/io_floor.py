"""The I/O floor: read and write the same label file with SimpleITK, nothing else."""

import sys

import SimpleITK as sitk

sitk.WriteImage(sitk.ReadImage(sys.argv[1]), sys.argv[2], useCompression=True)
