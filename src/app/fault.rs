//! Motor faults as the CLI gives them: `MOTOR:MULT[@T]` or `MOTOR:LO..HI[@T]` — motor
//! 1..=8 at MULT × R0 from t = T s (0 by default), or the envs spread evenly over LO..HI.
//! Shared by `fly` and `identify`.

use serde::Serialize;

use crate::error::{Error, Result};

/// A fault: motor `motor` (1..=8) goes to `lo`..`hi` × R0 at `at` s (envs spread evenly
/// over the range: env e of N gets lo + (hi − lo)·e/(N − 1)).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Fault {
    pub motor: usize,
    pub lo: f32,
    pub hi: f32,
    pub at: f32,
}

impl Fault {
    pub fn mult(&self, env: usize, n: usize) -> f32 {
        if n <= 1 {
            self.lo
        } else {
            self.lo + (self.hi - self.lo) * env as f32 / (n - 1) as f32
        }
    }
}

/// Parses `MOTOR:MULT[@T]` or `MOTOR:LO..HI[@T]`, e.g. `3:8@2` or `3:1..10@2` (T in s,
/// default 0).
pub fn parse_fault(s: &str) -> Result<Fault> {
    let err = |why: &str| {
        Error::config(
            "fault",
            format!("`{s}`: {why}; expected MOTOR:MULT[@T] or MOTOR:LO..HI[@T], e.g. 3:8@2"),
        )
    };
    let (body, at) = match s.split_once('@') {
        Some((b, t)) => (
            b,
            t.trim()
                .parse::<f32>()
                .map_err(|_| err("the time after @ is not a number"))?,
        ),
        None => (s, 0.0),
    };
    let (m, k) = body.split_once(':').ok_or_else(|| err("no `:`"))?;
    let motor: usize = m.trim().parse().map_err(|_| err("MOTOR is not 1..8"))?;
    let (lo, hi) = match k.split_once("..") {
        Some((a, b)) => (a.trim().parse::<f32>(), b.trim().parse::<f32>()),
        None => (k.trim().parse::<f32>(), k.trim().parse::<f32>()),
    };
    let (lo, hi) = (
        lo.map_err(|_| err("MULT is not a number"))?,
        hi.map_err(|_| err("MULT is not a number"))?,
    );
    if !(1..=8).contains(&motor) {
        return Err(err(&format!("motor {motor} is not in 1..=8")));
    }
    for v in [lo, hi] {
        if !v.is_finite() || !(0.05..=100.0).contains(&v) {
            return Err(err(&format!("multiplier {v} is outside 0.05..=100")));
        }
    }
    if !at.is_finite() || at < 0.0 {
        return Err(err(&format!("fault time {at} s is not ≥ 0")));
    }
    Ok(Fault { motor, lo, hi, at })
}

/// The control step at whose end a fault is set: it acts from the next step on.
pub fn fault_step(f: &Fault, dt: f32) -> u32 {
    (f.at / dt).round() as u32
}

/// Refuses a fault at or after the end of a `seconds` long flight, and two faults of one
/// motor from the same control step (one would silently replace the other).
pub fn check_faults(faults: &[Fault], seconds: f32) -> Result<()> {
    let dt = crate::envs::octorotor::OctoConfig::default().dt;
    for (i, f) in faults.iter().enumerate() {
        if let Some(g) = faults[..i]
            .iter()
            .find(|g| g.motor == f.motor && fault_step(g, dt) == fault_step(f, dt))
        {
            return Err(Error::config(
                "fault",
                format!(
                    "motor {} is given twice from t = {} s ({}..{} and {}..{} × R0); \
                     give one --fault per motor and time",
                    f.motor, f.at, g.lo, g.hi, f.lo, f.hi
                ),
            ));
        }
    }
    for f in faults {
        if f.at >= seconds {
            return Err(Error::config(
                "fault",
                format!(
                    "motor {} at t = {} s is outside the {seconds} s flight",
                    f.motor, f.at
                ),
            ));
        }
    }
    Ok(())
}
