"""The HDF5 backend: one .h5 file; its file layout, merge, undo log and journal."""
