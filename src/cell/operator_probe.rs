//! The operator as the measuring instrument: the repeatability test's tip
//! measured with a ruler and typed in (`--probe operator`). Reads its
//! answers a line at a time from any source and prompts on any `Write`, so
//! that a test can answer it.

use std::io::Write;

use super::measure::{JointProbe, ProbeError, TipProbe};
use crate::arm::Joints;

/// Asks for each tip position on `prompt` and reads the answer with
/// `read_line` (which appends one line to the string and returns its
/// length in bytes, 0 at the end of input).
pub struct OperatorProbe<R: FnMut(&mut String) -> std::io::Result<usize>, W: Write> {
    read_line: R,
    prompt: W,
}

impl<R: FnMut(&mut String) -> std::io::Result<usize>, W: Write> OperatorProbe<R, W> {
    pub fn new(read_line: R, prompt: W) -> Self {
        OperatorProbe { read_line, prompt }
    }
}

/// One line of the terminal. Standard input is locked for that line only:
/// the home pose is confirmed on the same terminal between the answers.
fn terminal_line(line: &mut String) -> std::io::Result<usize> {
    std::io::stdin().read_line(line)
}

type LineReader = fn(&mut String) -> std::io::Result<usize>;

impl OperatorProbe<LineReader, std::io::Stdout> {
    /// The operator at this terminal.
    pub fn terminal() -> Self {
        OperatorProbe::new(terminal_line, std::io::stdout())
    }
}

/// An answer `x,y` (table cm) as a tip on the table.
pub fn parse_tip_answer(line: &str) -> Result<[f64; 3], ProbeError> {
    let bad = || ProbeError::BadAnswer {
        answer: line.trim().to_string(),
    };
    let v: Vec<f64> = line
        .split(',')
        .map(|s| s.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| bad())?;
    match v[..] {
        [x, y] if x.is_finite() && y.is_finite() => Ok([x, y, 0.0]),
        _ => Err(bad()),
    }
}

impl<R: FnMut(&mut String) -> std::io::Result<usize>, W: Write> JointProbe for OperatorProbe<R, W> {
    fn joint(&mut self, _i: usize, _guess: &Joints) -> Result<f64, ProbeError> {
        Err(ProbeError::NoJointAngles {
            probe: "the operator",
        })
    }
    fn measures(&self, _i: usize) -> bool {
        false
    }
}

impl<R: FnMut(&mut String) -> std::io::Result<usize>, W: Write> TipProbe for OperatorProbe<R, W> {
    fn tip_cm(&mut self, _planned: &Joints) -> Result<[f64; 3], ProbeError> {
        write!(self.prompt, "measured tip position x,y (table cm): ")
            .and_then(|_| self.prompt.flush())
            .map_err(ProbeError::Terminal)?;
        let mut line = String::new();
        (self.read_line)(&mut line).map_err(ProbeError::Terminal)?;
        parse_tip_answer(&line)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_operators_answers_become_tips_or_name_what_was_typed() {
        use std::io::BufRead;
        let mut input = std::io::Cursor::new("13.2, 9.8\n13,x\n1,2,3\n");
        let mut prompt = Vec::new();
        let mut p = OperatorProbe::new(|l: &mut String| input.read_line(l), &mut prompt);
        let home = Joints::default();
        assert_eq!(p.tip_cm(&home).unwrap(), [13.2, 9.8, 0.0]);
        for typed in ["13,x", "1,2,3"] {
            match p.tip_cm(&home) {
                Err(ProbeError::BadAnswer { answer }) => assert_eq!(answer, typed),
                other => panic!("{typed}: {other:?}"),
            }
        }
        // no more input: an empty answer is a bad one, not a tip
        assert!(matches!(p.tip_cm(&home), Err(ProbeError::BadAnswer { .. })));
        assert!(!p.measures(0));
        let shown = String::from_utf8(prompt).unwrap();
        assert_eq!(shown.matches("measured tip position").count(), 4);
        assert!(parse_tip_answer("nan,1").is_err());
    }
}
