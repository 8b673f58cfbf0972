"""Pictures of traces: overlays on the query image, 3D views, side-by-side comparisons."""

from tracegen.viz.overlay import OverlayStyle, render_overlay, save_overlay
from tracegen.viz.plot3d import save_trace_3d

__all__ = ["OverlayStyle", "render_overlay", "save_overlay", "save_trace_3d"]
