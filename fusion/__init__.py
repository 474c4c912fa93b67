"""gaitdash's numeric core: the paper's double-stage data fusion, pure computation."""
