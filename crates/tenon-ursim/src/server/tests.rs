//! The script port's program parsing.
use super::text::{ProgramScanner, program_offset};

#[test]
fn programs_are_found_between_def_and_end_in_column_zero() {
    let text = "def a():\n  x = 1\n  if x:\n  end\nend\ndef b():\n  y\n";
    let mut scan = ProgramScanner::default();
    let p = scan.push(text.as_bytes());
    assert_eq!(p, ["def a():\n  x = 1\n  if x:\n  end\nend\n"]);
    assert_eq!(scan.buffered(), "def b():\n  y\n".len());
    let p = scan.push(b"end\n");
    assert_eq!(p, ["def b():\n  y\nend\n"]);
    assert_eq!(scan.buffered(), 0);
}

/// Issue 27 item 5: the scanner is incremental (each byte looked at once), and what it finds
/// does not depend on how the bytes arrive.
#[test]
fn programs_fed_byte_by_byte_are_the_programs_fed_at_once() {
    let text = "textmsg(1)\ndef a():\n  x\nend\n\nsec b():\n  y\r\nend\r\ndef c():\n  z";
    let mut whole = ProgramScanner::default();
    let at_once = whole.push(text.as_bytes());
    let mut bytes = ProgramScanner::default();
    let mut one_by_one = Vec::new();
    for b in text.as_bytes() {
        one_by_one.extend(bytes.push(std::slice::from_ref(b)));
    }
    assert_eq!(at_once, one_by_one);
    assert_eq!(at_once.len(), 2);
    assert_eq!(whole.buffered(), bytes.buffered());
    assert_eq!(whole.buffered(), "def c():\n  z".len());
}

#[test]
fn the_register_offset_is_read_from_either_program() {
    assert_eq!(program_offset(&tenon_rtde::robot::control_script(24)), 24);
    assert_eq!(program_offset(&tenon_rtde::robot::control_script(0)), 0);
    assert_eq!(
        program_offset("def x():\n  # int register offset\n24\nend\n"),
        24
    );
    assert_eq!(program_offset("def x():\nend\n"), 0);
}
