"""ITK MorphologicalContourInterpolator as a whole process: read, interpolate, write.

    python benchmarks/itk_fill.py IN OUT [--axis 2]
"""

import sys

import itk


def main():
    src, dst = sys.argv[1], sys.argv[2]
    axis = int(sys.argv[4]) if len(sys.argv) > 4 and sys.argv[3] == "--axis" else 2
    img = itk.imread(src)
    f = itk.MorphologicalContourInterpolator.New(img)
    f.SetAxis(axis)
    f.Update()
    itk.imwrite(f.GetOutput(), dst, compression=True)


if __name__ == "__main__":
    main()
