//! Ray-cast depth rendering of triangle meshes (owned by the synth work; see issue 3).
