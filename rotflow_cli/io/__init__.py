"""The only layer that touches SimpleITK and pydicom, and where indices meet millimetres."""
