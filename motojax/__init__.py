"""motojax: a JAX-accelerated batch docking solver for mobile manipulation."""
