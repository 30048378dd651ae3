//! Captions as a person would type them, from the templates' training captions.
//!
//! The phrasings of [`crate::caption`] are templates: every training caption starts with one of
//! four subjects or none, joins segments with one of three connectors, writes numbers as words and
//! keeps every article. People do not: they write "a man", "make the robot ...", "3 squats",
//! "with left hand", "walk forward. then squat", and leave the full stop out. [`widen`] rewrites a
//! training caption in such surface forms, keeping what it says. It never writes what only the
//! held-out phrasings use (their subject "The humanoid", connector "and afterwards", or any of
//! their alternatives), so a test prompt in a held-out phrasing stays unlike every training caption.

use gentrack_rng::Noise;

use crate::caption::capitalise;

/// Subjects of third-person captions that [`crate::caption`]'s training phrasings use.
const TRAIN_SUBJECTS: [&str; 4] = ["A person ", "The robot ", "Someone ", "A humanoid robot "];

/// Third-person subjects a person might write instead.
const SUBJECTS: [&str; 12] = [
    "A person",
    "Someone",
    "The robot",
    "A humanoid robot",
    "A man",
    "A woman",
    "The person",
    "A robot",
    "The G1 robot",
    "A character",
    "This person",
    "The G1",
];

/// Openings of a request: each is followed by the instruction's base form.
const REQUESTS: [&str; 7] = [
    "Please ",
    "I want the robot to ",
    "Make the robot ",
    "Have the robot ",
    "Robot, ",
    "Can you ",
    "Now ",
];

/// Openings before a third-person caption's subject (lower-cased after them).
const SCENES: [&str; 3] = ["In this clip, ", "Here ", "Watch as "];

/// Connectors the templates write, and what a person might write instead.
const CONNECTORS: [&str; 3] = [", then ", " and then ", ", after that "];
const WIDE_CONNECTORS: [&str; 7] = [
    ", then ",
    " then ",
    ". Then ",
    "; then ",
    ", next ",
    " and next ",
    ", and then ",
];

/// Number words of the templates and their digits.
const NUMBERS: [(&str, &str); 6] = [
    ("three times", "3 times"),
    ("three squats", "3 squats"),
    ("two squats", "2 squats"),
    ("twice", "two times"),
    ("ninety degrees", "90 degrees"),
    ("a full circle", "360 degrees"),
];

/// Body parts after which "the" may go ("with left hand").
const DROPPABLE_ARTICLES: [&str; 6] = [
    "the left ",
    "the right ",
    "the torso",
    "the upper body",
    "the waist",
    "the arms",
];

/// Adverbs of pace and their plain synonyms (none of them a held-out alternative).
const SYNONYMS: [(&str, &[&str]); 4] = [
    (" slowly", &[" slow", " gently", " carefully"]),
    (" quickly", &[" fast", " swiftly", " speedily"]),
    (" briskly", &[" quickly", " with speed"]),
    (" leisurely", &[" slowly", " in a relaxed way"]),
];

/// `s` with its first character in lower case.
fn decapitalise(s: &str) -> String {
    let mut c = s.chars();
    match c.next() {
        Some(f) => f.to_lowercase().collect::<String>() + c.as_str(),
        None => String::new(),
    }
}

/// One rewriting of a training caption of [`crate::caption`] (same meaning, other surface).
pub fn widen(caption: &str, n: &mut Noise) -> String {
    let body = caption.strip_suffix('.').unwrap_or(caption);
    // Whether the sentence still starts with its subject or verb ("First, ..." may go before).
    let mut plain_start = true;
    let mut text = match TRAIN_SUBJECTS.iter().find(|s| body.starts_with(*s)) {
        Some(subject) => {
            let rest = &body[subject.len()..];
            let who = *n.pick(&SUBJECTS);
            if n.chance(0.25) {
                plain_start = false;
                format!("{}{} {rest}", n.pick(&SCENES), decapitalise(who))
            } else {
                format!("{who} {rest}")
            }
        }
        // An instruction: its verbs are in the base form, which every request takes.
        None if n.chance(0.6) => {
            plain_start = false;
            format!("{}{}", n.pick(&REQUESTS), decapitalise(body))
        }
        None => body.to_owned(),
    };
    if CONNECTORS.iter().any(|c| text.contains(c)) && n.chance(0.7) {
        // One left-to-right pass: a rewritten connector may contain a template's (", and then ").
        let mut out = String::with_capacity(text.len() + 16);
        let mut rest = text.as_str();
        while !rest.is_empty() {
            match CONNECTORS.iter().find(|c| rest.starts_with(*c)) {
                Some(c) => {
                    out.push_str(n.pick::<&str>(&WIDE_CONNECTORS));
                    rest = &rest[c.len()..];
                }
                None => {
                    let ch = rest.chars().next().expect("not empty");
                    out.push(ch);
                    rest = &rest[ch.len_utf8()..];
                }
            }
        }
        text = if plain_start && n.chance(0.3) {
            format!("First, {}", decapitalise(&out))
        } else {
            out
        };
    }
    for (word, digits) in NUMBERS {
        if text.contains(word) && n.chance(0.6) {
            text = text.replace(word, digits);
        }
    }
    if n.chance(0.4) {
        for article in DROPPABLE_ARTICLES {
            text = text.replace(article, &article["the ".len()..]);
        }
    }
    for (adverb, plain) in SYNONYMS {
        if text.contains(adverb) && n.chance(0.5) {
            text = text.replacen(adverb, n.pick::<&str>(plain), 1);
        }
    }
    let text = capitalise(&text);
    match n.below(4) {
        0 => text.to_lowercase(),
        1 => text,
        _ => format!("{text}."),
    }
}

/// Up to `count` distinct rewritings of `captions` (in turn), none of them one of `captions`.
pub fn widened(captions: &[String], n: &mut Noise, count: usize) -> Vec<String> {
    let mut out: Vec<String> = Vec::with_capacity(count);
    if captions.is_empty() {
        return out;
    }
    for k in 0..count * 4 {
        let c = widen(&captions[k % captions.len()], n);
        if !out.contains(&c) && !captions.contains(&c) {
            out.push(c);
        }
        if out.len() == count {
            break;
        }
    }
    out
}
