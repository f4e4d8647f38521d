//! The ata coordinator (binary `ata`, issue 4): it will expand experiment
//! files into job graphs, lease jobs to workers over Zenoh, and write the
//! MCAP run log. The foundation issue needs nothing of it beyond its place in
//! the workspace and its dependency on `ata-common` alone (never on the
//! worker), so it holds no code yet.
