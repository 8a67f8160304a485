"""`gonio live`: a local web page for aligning the sample before a capture.

- `view.py`: one camera frame -> what the page shows (linear radiance, clipping, histogram, the
  detected window and its radiance through `analysis.window`, the overlay PNG);
- `rig_loop.py`: the one thread that owns the rig: captures continuously, runs the page's
  commands (move, step, exposure/gain) between frames, publishes the latest view;
- `server.py`: the HTTP interface (starlette on uvicorn) with its access checks (token, Host,
  Origin, POST-only state changes) and the static page in `static/`.
"""
