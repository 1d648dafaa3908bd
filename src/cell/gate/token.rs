//! The pass every MOVE carries. It lives in a module of its own so that its
//! one constructor is private to [`super`], the motion gate: the cell's
//! ports name the type, and nothing outside the gate can make one.

/// Permission for one MOVE, made by the motion gate
/// ([`super::MotionGate`]) after it has checked the command, and used up by
/// the [`crate::cell::ports::ArmDriver`] that sends it. It is neither
/// `Clone` nor `Copy`, and only the gate can build one, so a MOVE sent any
/// other way does not compile.
///
/// A driver names the type (this compiles):
/// ```
/// fn sends(_pass: pickcell::cell::gate::GateToken) {}
/// ```
/// but outside the gate nobody can make one, neither by its constructor
/// ```compile_fail,E0624
/// let pass = pickcell::cell::gate::GateToken::new();
/// ```
/// nor by its fields:
/// ```compile_fail,E0451
/// let pass = pickcell::cell::gate::GateToken { _private: () };
/// ```
#[derive(Debug)]
pub struct GateToken {
    _private: (),
}

impl GateToken {
    /// Only the gate checks moves, so only the gate issues passes.
    pub(super) fn new() -> GateToken {
        GateToken { _private: () }
    }
}
