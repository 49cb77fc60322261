//! Uploaded logged transitions: a valid file round-trips to trajectories, and each bad row is
//! rejected with its row number and field.

use bopah::data::dataset::{parse_csv, parse_jsonl, Dimensions};
use bopah::data::limits::DatasetLimits;

const LIMITS: DatasetLimits = DatasetLimits::NONE;

const GOOD: &str = r#"{"episode": 0, "step": 0, "state": 0, "action": 1, "reward": 0.0, "next_state": 2, "terminal": false}
{"episode": "b", "state": 3, "action": 0, "reward": 1.5, "next_state": 3, "terminal": true, "behaviour_prob": 0.25}
{"episode": 0, "step": 1, "state": 2, "action": 0, "reward": 1.0, "next_state": 4, "terminal": false, "timeout": true}
"#;

fn replace_line(text: &str, n: usize, line: &str) -> String {
    text.lines()
        .enumerate()
        .map(|(i, l)| if i == n { line } else { l })
        .collect::<Vec<_>>()
        .join("\n")
}

#[test]
fn a_valid_jsonl_upload_groups_episodes_and_infers_sizes() {
    let d = parse_jsonl(GOOD.as_bytes(), Dimensions::default(), &LIMITS).unwrap();
    assert_eq!((d.states, d.actions), (5, 2));
    assert_eq!(d.episodes.len(), 2);
    assert_eq!(d.episodes[0].id, "0");
    assert_eq!(d.episodes[0].steps.len(), 2, "rows of episode 0 are grouped");
    assert!(d.episodes[0].steps[1].timeout && !d.episodes[0].steps[1].terminal);
    assert_eq!(d.episodes[1].steps[0].behaviour_prob, Some(0.25));
    assert_eq!(d.transitions(), 3);
    let t = d.trajectories();
    assert_eq!((t[0][1].state, t[0][1].next_state, t[0][1].reward), (2, 4, 1.0));
}

#[test]
fn csv_and_jsonl_give_the_same_dataset() {
    let csv = "episode,step,state,action,reward,next_state,terminal,timeout,behaviour_prob\n\
               0,0,0,1,0.0,2,false,,\n\
               b,,3,0,1.5,3,true,,0.25\n\
               0,1,2,0,1.0,4,false,true,\n";
    let a = parse_csv(csv.as_bytes(), Dimensions::default(), &LIMITS).unwrap();
    let b = parse_jsonl(GOOD.as_bytes(), Dimensions::default(), &LIMITS).unwrap();
    assert_eq!(a, b);
}

#[test]
fn bad_jsonl_rows_name_their_row_and_field() {
    let dims = Dimensions {
        states: Some(5),
        actions: Some(2),
    };
    let cases: Vec<(&str, String, usize, &str)> = vec![
        ("malformed json", replace_line(GOOD, 1, "{\"episode\": 1,"), 2, "row"),
        ("not an object", replace_line(GOOD, 0, "[1, 2]"), 1, "row"),
        ("nan reward", GOOD.replace("\"reward\": 1.5", "\"reward\": NaN"), 2, "reward"),
        ("infinite reward", GOOD.replace("\"reward\": 1.0", "\"reward\": -Infinity"), 3, "reward"),
        ("string reward", GOOD.replace("\"reward\": 0.0", "\"reward\": \"0\""), 1, "reward"),
        ("missing reward", GOOD.replace("\"reward\": 0.0, ", ""), 1, "reward"),
        ("missing state", GOOD.replace("\"state\": 3, ", ""), 2, "state"),
        ("negative state", GOOD.replace("\"state\": 3", "\"state\": -1"), 2, "state"),
        ("fractional action", GOOD.replace("\"action\": 1,", "\"action\": 1.5,"), 1, "action"),
        ("state out of range", GOOD.replace("\"next_state\": 4", "\"next_state\": 5"), 3, "next_state"),
        ("action out of range", GOOD.replace("\"action\": 1,", "\"action\": 2,"), 1, "action"),
        ("terminal not a bool", GOOD.replace("\"terminal\": true", "\"terminal\": \"yes\""), 2, "terminal"),
        ("missing terminal", GOOD.replace(", \"terminal\": false}", "}"), 1, "terminal"),
        ("negative step", GOOD.replace("\"step\": 1", "\"step\": -1"), 3, "step"),
        ("step not increasing", GOOD.replace("\"step\": 1", "\"step\": 0"), 3, "step"),
        ("empty episode id", GOOD.replace("\"episode\": \"b\"", "\"episode\": \"\""), 2, "episode"),
        ("missing episode", GOOD.replace("\"episode\": \"b\", ", ""), 2, "episode"),
        ("behaviour prob 0", GOOD.replace("\"behaviour_prob\": 0.25", "\"behaviour_prob\": 0"), 2, "behaviour_prob"),
        ("behaviour prob > 1", GOOD.replace("\"behaviour_prob\": 0.25", "\"behaviour_prob\": 1.5"), 2, "behaviour_prob"),
        ("row after terminal", format!("{GOOD}{{\"episode\": \"b\", \"state\": 1, \"action\": 0, \"reward\": 0, \"next_state\": 1, \"terminal\": false}}\n"), 4, "episode"),
        ("empty body", String::new(), 0, "body"),
    ];
    for (name, text, row, field) in cases {
        let e = parse_jsonl(text.as_bytes(), dims, &LIMITS).expect_err(name);
        assert_eq!((e.row, e.field.as_str()), (row, field), "{name}: {e}");
    }
}

#[test]
fn bad_csv_rows_name_their_record_and_field() {
    let header = "episode,step,state,action,reward,next_state,terminal\n";
    let cases = [
        (
            "missing column",
            "episode,state,action,reward,next_state\n0,0,0,0,0\n".to_string(),
            0,
            "terminal",
        ),
        ("nan reward", format!("{header}0,0,0,0,NaN,1,false\n"), 1, "reward"),
        ("text state", format!("{header}0,0,zero,0,0,1,false\n"), 1, "state"),
        ("bad bool", format!("{header}0,0,0,0,0,1,maybe\n"), 1, "terminal"),
        ("wrong field count", format!("{header}0,0,0,0,0,1\n"), 1, "row"),
        (
            "decreasing step",
            format!("{header}0,3,0,0,0,1,false\n0,2,1,0,0,1,false\n"),
            2,
            "step",
        ),
    ];
    for (name, text, row, field) in cases {
        let e = parse_csv(text.as_bytes(), Dimensions::default(), &LIMITS).expect_err(name);
        assert_eq!((e.row, e.field.as_str()), (row, field), "{name}: {e}");
    }
}
