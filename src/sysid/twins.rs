//! Identification's side of the twin checks (`gpu::twins`): the twin tables of the filter
//! kernels' shader files, the layouts of their argument and lane structs, and the kernels
//! composed with default settings — each identified env's UKF and particle filter, and its
//! step kernel with the UKF fused in.

use crate::engine::twins::check_kernel;
use crate::envs::assist::{Assist, AssistConfig};
use crate::envs::octorotor::{OctoConfig, Octorotor};
use crate::error::Result;
use crate::gpu::twins::{Kernel, TwinSet};
use crate::sysid::{assist, fmath, octorotor};

/// What identification states for the twin checks.
pub fn twin_set() -> Result<TwinSet> {
    let octo_config = OctoConfig::default();
    let octo = Octorotor::new(octo_config.clone())?;
    let assist_env = Assist::new(AssistConfig::default())?;
    let octo_noise = octorotor::model::SensorNoise {
        w: 2.0,
        v: 0.0,
        i: 0.0,
    };
    let assist_noise = assist::model::AssistNoise::default();
    let octo_ukf =
        octorotor::ukf::Ukf::fused_filter(&octo_config, &Default::default(), octo_noise)?;
    let assist_ukf = assist::ukf::AssistUkf::fused_filter(
        &assist_env.consts,
        &Default::default(),
        assist_noise,
    )?;
    let mut kernels = vec![
        check_kernel("octorotor + fused UKF", &octo, Some(&octo_ukf))?,
        check_kernel("assist + fused UKF", &assist_env, Some(&assist_ukf))?,
    ];
    kernels.extend(octorotor::kernels::default_sources(
        &octo_config,
        octo_noise,
    )?);
    let dt = assist_env.consts.dt;
    kernels.push(Kernel {
        name: "assist UKF".into(),
        source: assist::ukf::kernel::source(
            &assist_env.consts,
            &assist::ukf::AssistUkfConfig::default().coefficients(dt, &assist_noise),
        ),
    });
    kernels.push(Kernel {
        name: "assist particle filter".into(),
        source: assist::pf::kernel::source(
            &assist_env.consts,
            &assist::pf::AssistPfConfig::default().consts(dt, &assist_noise),
        ),
    });
    Ok(TwinSet {
        tables: vec![
            &fmath::TWINS,
            &assist::model::TWINS,
            &assist::model::ROWS_TWINS,
            &assist::ukf::kernel::KERNEL_TWINS,
            &assist::ukf::kernel::ROW_TWINS,
            &assist::ukf::kernel::FUSED_TWINS,
            &assist::pf::kernel::TWINS,
            &octorotor::kernels::KERNELS_TWINS,
            &octorotor::kernels::FILTER_TWINS,
            &octorotor::kernels::UKF_FUSED_TWINS,
        ],
        layouts: vec![
            octorotor::kernels::args_layout(),
            octorotor::kernels::ukf_lanes_layout(),
            assist::ukf::kernel::args_layout(),
            assist::pf::kernel::args_layout(),
        ],
        unmirrored: Vec::new(),
        kernels,
    })
}
