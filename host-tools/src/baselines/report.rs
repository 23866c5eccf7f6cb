//! The comparison as text: the terminal table (`table3.txt`) and the Markdown file
//! (`table3.md`).

use std::fmt::Write as _;

use super::{Comparison, MethodResult, PAIRED_REFERENCE, PairedDifference};
use crate::metrics::Interval;

fn opt(v: Option<f64>, p: usize) -> String {
    v.map_or("-".into(), |x| format!("{x:.p$}"))
}

fn pct(v: Option<f64>) -> String {
    v.map_or("-".into(), |x| format!("{:.1}%", 100.0 * x))
}

fn interval(v: Option<Interval>, p: usize) -> String {
    v.map_or("-".into(), |i| format!("{:.p$}-{:.p$}", i.lo, i.hi))
}

const HEADER: [&str; 12] = [
    "method",
    "IOU(p)",
    "95 % CI",
    "IOU",
    "DCI",
    "DCI(p)",
    "95 % CI",
    "val nom.",
    "alarms",
    "asked",
    "lead",
    "thresholds",
];
/// Widths of the terminal table's middle columns (`HEADER[1..11]`).
const WIDTHS: [usize; 10] = [8, 12, 8, 8, 8, 12, 8, 8, 7, 6];

/// What the `asked` and `lead` columns count.
fn lead_caption() -> String {
    format!(
        "asked: takeovers with an alarm in the {} steps before them; lead: mean steps from the start \
         of that alarm run to the takeover",
        crate::pipeline::LEAD_WINDOW
    )
}

fn cells(r: &MethodResult) -> [String; 12] {
    [
        r.method.clone(),
        opt(r.iou_pooled, 3),
        interval(r.iou_pooled_interval, 3),
        opt(r.iou, 3),
        opt(r.dci, 1),
        opt(r.dci_pooled, 1),
        interval(r.dci_pooled_interval, 1),
        pct(r.val_nominal_rate),
        pct(Some(r.test_alarm_rate)),
        format!("{}/{}", r.lead.anticipated, r.lead.interventions),
        opt(r.lead.mean_lead, 1),
        r.thresholds.clone(),
    ]
}

fn paired_caption(c: &Comparison, reference: &str, which: &str) -> String {
    let b = crate::metrics::Bootstrap::default();
    format!(
        "{which}'s IOU(p) and DCI(p) by the rule minus {reference}'s, paired over the {} test episodes \
         ({} bootstrap resamples; \"ahead\": the share of them where the method's IOU(p) is the \
         higher; a DCI(p) difference below 0: the method is the closer to the interventions)",
        c.test_episodes, b.resamples
    )
}

/// The paired tables: every method against the tree head, and the monitor's rows against the
/// strongest plain classifier, each as (heading, caption, rows); empty ones left out.
fn paired_sections(c: &Comparison) -> Vec<(String, String, &[PairedDifference])> {
    let mut sections = Vec::new();
    if !c.paired.is_empty() {
        let caption = paired_caption(c, PAIRED_REFERENCE, "Every method");
        sections.push(("Paired against the tree head".to_string(), caption, &c.paired[..]));
    }
    if let Some(plain) = c.plain_reference.as_deref().filter(|_| !c.paired_plain.is_empty()) {
        let heading = format!("Paired against the strongest plain classifier, {plain}");
        let caption = format!(
            "{}; the plain classifier is the one with the highest test IOU(p), the hardest for the monitor",
            paired_caption(c, plain, "Each monitor row")
        );
        sections.push((heading, caption, &c.paired_plain[..]));
    }
    sections
}

fn paired_cells(p: &PairedDifference) -> [String; 6] {
    let signed = |x: f64, d: usize| format!("{x:+.d$}");
    let span = |v: Option<Interval>, d| {
        v.map_or("-".into(), |i| format!("{} to {}", signed(i.lo, d), signed(i.hi, d)))
    };
    [
        p.method.clone(),
        p.difference.map_or("-".into(), |x| signed(x, 3)),
        span(p.interval, 3),
        p.interval.map_or("-".into(), |i| format!("{:.0} %", 100.0 * i.above_zero)),
        p.dci_difference.map_or("-".into(), |x| signed(x, 1)),
        span(p.dci_interval, 1),
    ]
}

/// What the alarm steps table counts.
const STEPS_CAPTION: &str = "Test alarm steps by the rule, by where they fall: in the label's window \
     before a takeover (pre-intervention), earlier in a run of alarms that lasts until the takeover \
     (an early warning IOU counts as false), on other robot steps, and while a human drives \
     (takeovers, demonstrations)";

const STEPS_HEADER: [&str; 5] =
    ["method", "window", "earlier, until a takeover", "other robot steps", "human driving"];

fn steps_cells(r: &MethodResult) -> [String; 5] {
    let a = r.alarm_steps;
    [r.method.clone(), a.hits.to_string(), a.early.to_string(), a.other.to_string(), a.human.to_string()]
}

const PAIRED_HEADER: [&str; 6] =
    ["method", "IOU(p) diff.", "95 % interval", "ahead", "DCI(p) diff.", "95 % interval"];

fn table(rows: &[MethodResult]) -> String {
    let line = |c: &[String]| {
        let mut s = format!("{:<36}", c[0]);
        for (v, w) in c[1..11].iter().zip(WIDTHS) {
            let _ = write!(s, " {v:>w$}");
        }
        format!("{s}  {}\n", c[11])
    };
    let mut s = line(&HEADER.map(String::from));
    for r in rows {
        s.push_str(&line(&cells(r)));
    }
    s
}

pub(super) fn render_text(c: &Comparison) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "episodes: {} train, {} validation (of the training file{}), {} test; rule: at most {:.1} % alarms on nominal validation steps",
        c.train_episodes,
        c.val_episodes,
        left_out_text(c),
        c.test_episodes,
        100.0 * c.rate
    );
    let _ = writeln!(
        s,
        "gate candidates on validation at the chosen {} (beta at the rate; pooled IOU):",
        super::thresholds::logit_offset_text(c.gate.logit_offset)
    );
    for g in &c.gate_candidates {
        let _ = writeln!(
            s,
            "  K {} of P {:>2}: beta {:.3}, nominal alarms {:.1} %, val IOU {}",
            g.k,
            g.p,
            g.beta,
            100.0 * g.nominal_rate,
            opt(g.val_iou, 3)
        );
    }
    let _ = writeln!(
        s,
        "\nTable III analogue, thresholds by the rule (IOU(p) pooled over steps, IOU and DCI mean per episode; {}):",
        lead_caption()
    );
    s.push_str(&table(&c.by_rule));
    let line = |c: &[String]| {
        format!("{:<60} {:>12} {:>16} {:>6} {:>12} {:>16}\n", c[0], c[1], c[2], c[3], c[4], c[5])
    };
    for (_, caption, rows) in paired_sections(c) {
        let _ = writeln!(s, "\n{caption}:");
        s.push_str(&line(&PAIRED_HEADER.map(String::from)));
        for p in rows {
            s.push_str(&line(&paired_cells(p)));
        }
    }
    let _ = writeln!(s, "\n{STEPS_CAPTION}:");
    let line = |c: &[String]| format!("{:<60} {:>8} {:>26} {:>18} {:>14}\n", c[0], c[1], c[2], c[3], c[4]);
    s.push_str(&line(&STEPS_HEADER.map(String::from)));
    for r in &c.by_rule {
        s.push_str(&line(&steps_cells(r)));
    }
    let _ = writeln!(s, "\nat the int8 monitor's test alarm rate ({:.1} %):", 100.0 * c.equal_rate_target);
    s.push_str(&table(&c.equal_rate));
    if !c.float_rows.is_empty() {
        let _ = writeln!(s, "\nint8 and float monitor on the first {} test episodes:", c.float_episodes);
        s.push_str(&table(&c.float_rows));
    }
    let _ = writeln!(s, "({:.0} s)", c.seconds);
    s
}

fn md_table(rows: &[MethodResult]) -> String {
    let line = |c: &[String]| format!("| {} |\n", c.join(" | "));
    let mut s = line(&HEADER.map(String::from));
    s.push_str(&line(&vec!["---".to_string(); HEADER.len()]));
    for r in rows {
        s.push_str(&line(&cells(r)));
    }
    s
}

/// "; N failed episodes nobody stepped into left out", or nothing when there are none.
fn left_out_text(c: &Comparison) -> String {
    match c.left_out_episodes {
        0 => String::new(),
        n => format!("; {n} failed episodes nobody stepped into left out, as unlabelled"),
    }
}

pub(super) fn render_markdown(c: &Comparison) -> String {
    let mut s = format!(
        "# Shadowing comparison\n\n{} training, {} validation, {} test episodes{}. Rule: every threshold is set so that at most {:.1} % of the nominal validation steps alarm (a two-test method splits it between its tests, the split chosen by validation IOU); the monitor's K of P is the candidate with the best validation IOU at that rate. {}.\n\n## Thresholds by the rule\n\n",
        c.train_episodes,
        c.val_episodes,
        c.test_episodes,
        left_out_text(c),
        100.0 * c.rate,
        lead_caption()
    );
    s.push_str(&md_table(&c.by_rule));
    let line = |c: &[String]| format!("| {} |\n", c.join(" | "));
    for (heading, caption, rows) in paired_sections(c) {
        let _ = write!(s, "\n## {heading}\n\n{caption}.\n\n");
        s.push_str(&line(&PAIRED_HEADER.map(String::from)));
        s.push_str(&line(&vec!["---".to_string(); PAIRED_HEADER.len()]));
        for p in rows {
            s.push_str(&line(&paired_cells(p)));
        }
    }
    let _ = write!(s, "\n## Where the alarm steps fall\n\n{STEPS_CAPTION}.\n\n");
    s.push_str(&line(&STEPS_HEADER.map(String::from)));
    s.push_str(&line(&vec!["---".to_string(); STEPS_HEADER.len()]));
    for r in &c.by_rule {
        s.push_str(&line(&steps_cells(r)));
    }
    let _ =
        write!(s, "\n## At the int8 monitor's test alarm rate ({:.1} %)\n\n", 100.0 * c.equal_rate_target);
    s.push_str(&md_table(&c.equal_rate));
    if !c.float_rows.is_empty() {
        let _ = write!(s, "\n## int8 and float on the first {} test episodes\n\n", c.float_episodes);
        s.push_str(&md_table(&c.float_rows));
    }
    s
}
