//! Trackers: from a sequence of edge maps of one ROI to a displacement series.

pub mod particle_filter;
