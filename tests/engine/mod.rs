//! The engine: the runners, ξ as data, device-resident stepping.

// GPU runner vs CPU reference, determinism, chunking, sizes and bad input.
mod runner;
// ξ as data: tables/grids, offsets, measurements, streams, configs, layouts.
mod params;
// Device-resident stepping and device-side noise against the host path.
mod device_io;
