"""tracegen: TraceForge (videos -> 3D traces), TraceGen (image + instruction -> 3D trace), execution, sim."""

__version__ = "0.1.0"
