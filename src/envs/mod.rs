//! The envs, one folder each: its Rust model, its CPU twin and its shader (mirrored in
//! `shaders/envs/<env>/`), and its [`Env`](registry::Env) implementation. An env is
//! registered by one line below.

pub mod registry;

pub use registry::Env;

registry::envs! {
    octorotor::Octorotor as Octorotor = "octorotor";
    assist::Assist as Assist = "assist";
    pendulum::Pendulum as Pendulum = "pendulum";
    // The runner-plumbing test env (no physics).
    dummy::Dummy as Dummy = "dummy";
}
