"""The force-state map (the paper's Fig. 4) and its sections: the analysis
(:mod:`.analysis`), its figures (:mod:`.figures`) and its files
(:mod:`.files`, with ``write_map``, what ``identify map`` runs)."""

from .analysis import (
    ElasticFit,
    ForceStateMap,
    ForceStateSamples,
    RestoringSamples,
    StiffnessSection,
    axis_units,
    collect,
    damping_section,
    elastic_fit,
    estimate_inertia,
    grid_map,
    near_reversals,
    restoring_samples,
    stiffness_section,
)
from .figures import axis_labels, plot_damping, plot_map, plot_stiffness
from .files import write_csv, write_map, write_npz

__all__ = ["ElasticFit", "ForceStateMap", "ForceStateSamples", "RestoringSamples",
           "StiffnessSection", "axis_units", "collect", "damping_section", "elastic_fit",
           "estimate_inertia", "grid_map", "near_reversals", "restoring_samples",
           "stiffness_section", "axis_labels", "plot_damping", "plot_map", "plot_stiffness",
           "write_csv", "write_map", "write_npz"]
