"""Radiometric calibration: the camera's response (recovered from an exposure bracket), HDR merges
of bracketed visits, flat-field correction and the white reflectance standard.

- `response`: recovering the inverse response per channel (OpenCV's Robertson or Debevec method,
  imported lazily), its uncertainty, and the response file (JSON) that `[analysis] response =
  "file:PATH"` reads;
- `hdr`: merging the frames of one bracketed visit in linear space (per-pixel weights, clipped
  pixels left out);
- `flat`: the flat-field file (`[analysis] flat = "file:PATH"`) and its application;
- `white`: the absolute reflectance factor against the white standard.

Plain data in, plain data out: nothing here imports the rig, the simulator or acquisition.
"""
