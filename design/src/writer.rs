//! The text of a gain file written from its targets: the settings as the
//! targets give them, the solved gains, and comments generated from the
//! closed loop the gains realize (its poles at the nominal gap and each
//! loop's margins), so the comments cannot drift from the gains.

use std::fmt::Write as _;

use maglev_calibration::BogieParams;
use maglev_controllers::analysis::LoopMargins;
use maglev_controllers::gains::{FilterFile, FluxOnLoss, GainFile, LoopGains};
use maglev_controllers::gate::loop_field;
use maglev_controllers::LoopId;

use crate::place::{Placement, Realized};
use crate::poles::{coordinate_name, Pole};
use crate::targets::{PidTargets, Targets};

/// A gain as the file writes it: the shortest text that reads back to it.
fn number(v: f64) -> String {
    format!("{v:?}")
}

/// Comment lines, each wrapped at 90 columns.
fn comment(s: &mut String, lines: &[String]) {
    for l in lines {
        let mut line = String::from("#");
        for word in l.split(' ') {
            if line.len() + 1 + word.len() > 90 && line.len() > 1 {
                let _ = writeln!(s, "{line}");
                line = String::from("#");
            }
            line.push(' ');
            line.push_str(word);
        }
        let _ = writeln!(s, "{line}");
    }
}

/// A rate in rad/s: two decimals below 10, one above.
fn rate(v: f64) -> String {
    if v.abs() < 10.0 {
        format!("{v:.2}")
    } else {
        format!("{v:.1}")
    }
}

fn pole_text(p: &Pole) -> String {
    if p.is_real() {
        format!("{} rad/s", rate(p.s.re))
    } else {
        format!("{} rad/s at zeta {:.2}", rate(p.wn_rad_s()), p.zeta())
    }
}

fn target_text(r: &Realized) -> String {
    if r.target.is_pair {
        let wn = r.target.s.norm();
        format!("{} rad/s at zeta {:.2}", rate(wn), -r.target.s.re / wn)
    } else {
        format!("{} rad/s", rate(r.target.s.re))
    }
}

/// The comment lines of the placed poles of one loop (the field's targets).
fn placed_lines(params: &BogieParams, field: &str, on: &str, p: &Placement) -> Vec<String> {
    let mine: Vec<&Realized> = p
        .realized
        .iter()
        .filter(|r| r.target.field == field)
        .collect();
    let got: Vec<String> = mine.iter().map(|r| pole_text(&r.pole)).collect();
    let wanted: Vec<String> = mine.iter().map(|r| target_text(r)).collect();
    let worst = mine
        .iter()
        .map(|r| r.target.error(r.pole.s))
        .fold(0.0, f64::max);
    let gap_mm = params.gap.nominal_m * 1e3;
    vec![format!(
        "Placed on {on} at {gap_mm:.1} mm: the whole discrete loop's poles there are {} \
         (targets {}; {:.2} % off at most).",
        got.join(" and "),
        wanted.join(" and "),
        100.0 * worst
    )]
}

/// The slowest real pole and the slowest well-damped pair (zeta > 0.1) of
/// a coordinate below 200 rad/s, in words.
fn mode_poles(params: &BogieParams, poles: &[Pole], coordinate: &str) -> Option<String> {
    let of: Vec<&Pole> = poles
        .iter()
        .filter(|p| coordinate_name(params, p.coordinate) == coordinate && p.wn_rad_s() < 200.0)
        .collect();
    let real = of.iter().find(|p| p.is_real());
    let pair = of.iter().find(|p| !p.is_real() && p.zeta() > 0.1);
    let parts: Vec<String> = real.into_iter().chain(pair).map(|p| pole_text(p)).collect();
    (!parts.is_empty()).then(|| format!("{coordinate} {}", parts.join(" and ")))
}

/// The margins line of the loops set by `field` (the smallest over them).
fn margins_line(field: &str, margins: &[(LoopId, Option<LoopMargins>)]) -> Option<String> {
    let of: Vec<(LoopId, LoopMargins)> = margins
        .iter()
        .filter(|(id, _)| loop_field(*id) == field)
        .filter_map(|(id, m)| m.map(|m| (*id, m)))
        .collect();
    let (id, m) = of
        .iter()
        .min_by(|a, b| a.1.phase_margin_deg.total_cmp(&b.1.phase_margin_deg))?;
    let lower = of
        .iter()
        .map(|(_, m)| m.lower_gain_margin_db)
        .fold(f64::NEG_INFINITY, f64::max);
    let upper = of
        .iter()
        .map(|(_, m)| m.gain_margin_db)
        .fold(f64::INFINITY, f64::min);
    let down = if lower.is_finite() {
        format!(", down {:.1} dB", -lower)
    } else {
        String::new()
    };
    Some(format!(
        "Margins there, one loop open at a time ({id} the least): phase {:.1} deg at {:.0} rad/s, \
         gain up {upper:.1} dB{down}.",
        m.phase_margin_deg, m.crossover_rad_s
    ))
}

fn filter_table(s: &mut String, name: &str, f: &FilterFile) {
    let _ = writeln!(s, "[filters.{name}]");
    if let Some(v) = f.lowpass_hz {
        let _ = writeln!(s, "lowpass_hz = {}", number(v));
    }
    if let Some(v) = f.notch_hz {
        let _ = writeln!(s, "notch_hz = {}", number(v));
    }
    if let Some(v) = f.notch_q {
        let _ = writeln!(s, "notch_q = {}", number(v));
    }
    s.push('\n');
}

fn pid_table(s: &mut String, table: &str, g: &LoopGains) {
    let _ = writeln!(s, "[{table}]");
    let _ = writeln!(s, "kp_per_s2 = {}", number(g.kp_per_s2));
    let _ = writeln!(s, "ki_per_s3 = {}", number(g.ki_per_s3));
    let _ = writeln!(s, "kd_per_s = {}", number(g.kd_per_s));
    let _ = writeln!(s, "derivative_filter_s = {}", number(g.derivative_filter_s));
    let _ = writeln!(s, "accel_limit_per_s2 = {}", number(g.accel_limit_per_s2));
}

/// The gain file `name` (`six-decentralized`) of `targets` as placed.
pub fn gain_file_text(
    params: &BogieParams,
    name: &str,
    targets: &Targets,
    placement: &Placement,
    margins: &[(LoopId, Option<LoopMargins>)],
) -> String {
    let g: &GainFile = &placement.gains;
    let mut s = String::new();
    comment(&mut s, &targets.title);
    comment(
        &mut s,
        &[format!(
            "Written by `maglev-design place {name}` from targets/{name}.toml: edit the \
             targets, not this file. The comments give the closed loop the gains realize."
        )],
    );
    let _ = writeln!(
        s,
        "scheme = \"{}\"",
        match g.scheme {
            maglev_controllers::Scheme::Decentralized => "decentralized",
            maglev_controllers::Scheme::Centralized => "centralized",
        }
    );
    let ids: Vec<String> = g.magnets.iter().map(|i| i.to_string()).collect();
    let _ = writeln!(s, "magnets = [{}]", ids.join(", "));
    let _ = writeln!(s, "stagger = {}", g.stagger);
    let _ = writeln!(s, "current_limit_a = {}", number(g.current_limit_a));
    let _ = writeln!(s, "setpoint_rate_m_s = {}", number(g.setpoint_rate_m_s));
    s.push('\n');
    comment(&mut s, &targets.filters_note);
    filter_table(&mut s, "gap", &g.filters.gap);
    filter_table(&mut s, "lateral", &g.filters.lateral);
    filter_table(&mut s, "flux", &g.filters.flux);
    let pid_comment = |s: &mut String, field: &str, t: &PidTargets| {
        comment(s, &t.note);
        comment(s, &placed_lines(params, field, &t.on, placement));
        if field == "gap_loop" {
            let others: Vec<String> = ["roll", "pitch"]
                .iter()
                .filter_map(|c| mode_poles(params, &placement.poles, c))
                .collect();
            if !others.is_empty() {
                comment(s, &[format!("The same gains give {}.", others.join("; "))]);
            }
        }
        if let Some(line) = margins_line(field, margins) {
            comment(s, &[line]);
        }
    };
    if let (Some(t), Some(l)) = (&targets.gap_loop, &g.gap_loop) {
        pid_comment(&mut s, "gap_loop", t);
        pid_table(&mut s, "gap_loop", l);
    }
    if let (Some(t), Some(m)) = (&targets.modes, &g.modes) {
        let gains = m.listed();
        for ((mode, t), (_, l)) in t.listed().into_iter().zip(&gains) {
            let field = format!("modes.{}", mode.name());
            pid_comment(&mut s, &field, t);
            pid_table(&mut s, &field, l);
            s.push('\n');
        }
        s.pop();
    }
    if let (Some(t), Some(f)) = (&targets.flux_loop, &g.flux_loop) {
        s.push('\n');
        comment(&mut s, &t.note);
        comment(&mut s, &placed_lines(params, "flux_loop", &t.on, placement));
        if let Some(line) = margins_line("flux_loop", margins) {
            comment(&mut s, &[line]);
        }
        let _ = writeln!(s, "[flux_loop]");
        let _ = writeln!(s, "kp_a_per_wb = {}", number(f.kp_a_per_wb));
        let _ = writeln!(s, "ki_a_per_wb_s = {}", number(f.ki_a_per_wb_s));
    }
    if !targets.closing_note.is_empty() {
        s.push('\n');
        comment(&mut s, &targets.closing_note);
    }
    if !targets.magnet_loss_note.is_empty() || g.magnet_loss.is_some() {
        s.push('\n');
        comment(&mut s, &targets.magnet_loss_note);
    }
    if let Some(l) = g.magnet_loss {
        let _ = writeln!(s, "[magnet_loss]");
        let _ = writeln!(
            s,
            "flux_loop = \"{}\"",
            match l.flux_loop {
                FluxOnLoss::Keep => "keep",
                FluxOnLoss::Drop => "drop",
            }
        );
    }
    s
}
