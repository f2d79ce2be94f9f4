//! Farthest-point sampling and ball-query grouping for the handle segmenter (issue 6).
