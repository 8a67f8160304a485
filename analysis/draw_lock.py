"""The one lock for matplotlib drawing. matplotlib does not support drawing from several threads
at once (its font, text-layout and mathtext caches are shared), and drawing holds the GIL, so two
threads drawing together gain nothing. The threads that draw beside other work hold DRAW_LOCK for
the whole figure, from its creation to its PNG: the report's angle plot drawn ahead
(`analysis.report.plots.angle_plot_ahead`) and the map's PNGs (`analysis.maps.output`), which
`gonio analyze --map` draws on its background map thread. Its own module so that analysis.maps
takes it without importing the report."""

from __future__ import annotations

import threading

DRAW_LOCK = threading.Lock()
