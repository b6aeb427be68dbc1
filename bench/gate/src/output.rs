//! The CI gate's verdict in the forms CI systems read: JUnit XML (one test
//! case per check) and a Markdown table (a pull-request comment or a job
//! summary).

use crate::checks::{Check, CheckKind};

/// What one gate run decided, for the writers.
#[derive(Debug, Clone)]
pub struct GateSummary<'a> {
    /// The deciding attempt's checks.
    pub checks: &'a [Check],
    /// That attempt's number (from 1).
    pub attempt: u32,
    /// Attempts allowed.
    pub attempts: u32,
    /// Passed?
    pub pass: bool,
    /// Notes to show above the table (other machine, skipped gates).
    pub notes: &'a [String],
    /// The build measured (`git describe`).
    pub build: &'a str,
}

/// Where a gate writes its verdict besides its folder.
#[derive(Debug, Clone, Default)]
pub struct GateFiles {
    /// JUnit XML.
    pub junit: Option<std::path::PathBuf>,
    /// Markdown summary.
    pub summary_md: Option<std::path::PathBuf>,
}

impl GateFiles {
    /// Writes the JUnit and Markdown files that were asked for.
    pub fn write(&self, s: &GateSummary) -> anyhow::Result<()> {
        use anyhow::Context;
        let outputs = [
            (&self.junit, junit_xml as fn(&GateSummary) -> String),
            (&self.summary_md, summary_markdown),
        ];
        for (path, render) in outputs {
            if let Some(p) = path {
                loop_platform::fsutil::write_atomic(p, render(s).as_bytes())
                    .with_context(|| format!("cannot write {}", p.display()))?;
            }
        }
        Ok(())
    }
}

fn xml_escape(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for ch in s.chars() {
        match ch {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&apos;"),
            c => o.push(c),
        }
    }
    o
}

fn class_of(kind: CheckKind) -> &'static str {
    match kind {
        CheckKind::Deterministic => "bench.ci.deterministic",
        CheckKind::Timing => "bench.ci.timing",
        CheckKind::Outcome => "bench.ci.outcome",
    }
}

/// JUnit XML: a `testsuites` with one `testsuite`, one `testcase` per
/// check; a failed judged check carries a `failure` with a message, an
/// unjudged one is `skipped`.
pub fn junit_xml(s: &GateSummary) -> String {
    let failures = s.checks.iter().filter(|c| c.failed()).count();
    let skipped = s.checks.iter().filter(|c| !c.gated).count();
    let n = s.checks.len();
    let mut x = String::from("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n");
    x.push_str(&format!(
        "<testsuites name=\"bench ci\" tests=\"{n}\" failures=\"{failures}\" errors=\"0\" skipped=\"{skipped}\">\n"
    ));
    x.push_str(&format!(
        "  <testsuite name=\"bench ci (attempt {} of at most {}, build {})\" tests=\"{n}\" failures=\"{failures}\" errors=\"0\" skipped=\"{skipped}\">\n",
        s.attempt,
        s.attempts,
        xml_escape(s.build)
    ));
    for c in s.checks {
        x.push_str(&format!(
            "    <testcase classname=\"{}\" name=\"{}\" time=\"0\">",
            class_of(c.kind),
            xml_escape(&c.what)
        ));
        let msg = match c.effect_text() {
            Some(e) => format!(
                "shift {e}: lower bound exceeds {} ({})",
                c.limit_text(),
                c.basis
            ),
            None => format!(
                "{} exceeds {} ({})",
                c.value_text(),
                c.limit_text(),
                c.basis
            ),
        };
        if !c.gated {
            x.push_str(&format!(
                "<skipped message=\"{}\"/>",
                xml_escape(&format!(
                    "not judged on this machine: {} (limit {})",
                    c.value_text(),
                    c.limit_text()
                ))
            ));
        } else if !c.pass {
            x.push_str(&format!(
                "<failure message=\"{}\" type=\"regression\">{}</failure>",
                xml_escape(&msg),
                xml_escape(&msg)
            ));
        }
        x.push_str("</testcase>\n");
    }
    x.push_str("  </testsuite>\n</testsuites>\n");
    x
}

/// A Markdown table of the checks, under a one-line verdict.
pub fn summary_markdown(s: &GateSummary) -> String {
    let mut m = format!(
        "### bench ci: {} (attempt {} of at most {}, build `{}`)\n\n",
        if s.pass { "PASS" } else { "FAIL" },
        s.attempt,
        s.attempts,
        s.build
    );
    for n in s.notes {
        m.push_str(&format!("> {n}\n"));
    }
    if !s.notes.is_empty() {
        m.push('\n');
    }
    m.push_str(
        "| check | measured | limit | limit from | verdict |\n| --- | ---: | ---: | --- | --- |\n",
    );
    for c in s.checks {
        let verdict = if !c.gated {
            "not judged"
        } else if c.pass {
            "pass"
        } else {
            "**FAIL**"
        };
        m.push_str(&format!(
            "| {} | {} | {} | {} | {verdict} |\n",
            c.what.replace('|', "\\|"),
            c.measured_text(),
            c.limit_text(),
            c.basis.replace('|', "\\|")
        ));
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    fn checks() -> Vec<Check> {
        let mut skipped = Check::new("ratio <b>", CheckKind::Timing, 9.0, 1.0);
        skipped.gated = false;
        vec![
            Check::new("a & b", CheckKind::Deterministic, 0.0, 0.0).basis("exactly 0"),
            Check::new("compute p50", CheckKind::Timing, 12.5, 4.0)
                .unit("us")
                .basis("baseline x 2"),
            skipped,
        ]
    }

    #[test]
    fn junit_has_one_case_per_check_a_failure_and_a_skip() {
        let c = checks();
        let x = junit_xml(&GateSummary {
            checks: &c,
            attempt: 1,
            attempts: 3,
            pass: false,
            notes: &[],
            build: "v1-2-g<x>",
        });
        assert!(x.starts_with("<?xml"));
        assert_eq!(x.matches("<testcase ").count(), 3);
        assert!(x.contains("tests=\"3\" failures=\"1\" errors=\"0\" skipped=\"1\""));
        assert!(x.contains("name=\"a &amp; b\""));
        assert!(x.contains(
            "<failure message=\"12.5 us exceeds 4.000 us (baseline x 2)\" type=\"regression\">"
        ));
        assert!(x.contains("<skipped message="));
        assert!(x.contains("build v1-2-g&lt;x&gt;"));
    }

    #[test]
    fn markdown_table_marks_failures() {
        let c = checks();
        let notes = vec!["other machine".to_string()];
        let m = summary_markdown(&GateSummary {
            checks: &c,
            attempt: 2,
            attempts: 3,
            pass: false,
            notes: &notes,
            build: "abc",
        });
        assert!(m.starts_with("### bench ci: FAIL (attempt 2 of at most 3"));
        assert!(m.contains("> other machine"));
        assert!(m.contains("| compute p50 | 12.5 us | 4.000 us | baseline x 2 | **FAIL** |"));
        assert!(m.contains("| not judged |"));
        assert_eq!(
            m.lines()
                .filter(|l| l.starts_with("| ") && !l.starts_with("| ---"))
                .count(),
            4
        );
    }
}
