"""rtbench.core: what every backend builds on (scenes, camera, BVH builders and layouts, shading,
the Embree comparison's measures). It imports nothing else of rtbench: the application (runner,
results, report, CLI) and the backends (rtbench.tracers) import it, never the other way round."""
