//! The script port's program parsing.
use super::text::{program_offset, take_programs};

#[test]
fn programs_are_found_between_def_and_end_in_column_zero() {
    let text = "def a():\n  x = 1\n  if x:\n  end\nend\ndef b():\n  y\n";
    let (p, used) = take_programs(text);
    assert_eq!(p, ["def a():\n  x = 1\n  if x:\n  end\nend\n"]);
    assert_eq!(&text[used..], "def b():\n  y\n");
    let (p, _) = take_programs("def b():\n  y\nend\n");
    assert_eq!(p.len(), 1);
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
