//! Training captions reworded in a family of words no caption uses: the generator's validation
//! prompts for wording it has not read.
//!
//! The suite asks for its motions in held-out phrasings ([`crate::caption::Phrasing::HeldOut`]),
//! and a generator chosen on prompts in its training wording is chosen blind to how it takes words
//! it never read. The held-out alternatives themselves are the suite's and may not be used for
//! choosing anything, so [`reword`] swaps words of the training phrasings for synonyms that neither
//! they, [`crate::widen`] nor the held-out phrasings write (a test holds that), keeping what the
//! caption says: a validation motion's caption reworded is as new to the generator as a suite
//! prompt, and no test prompt is read to make it.

/// Training-phrasing words and what a reworded caption writes instead, lower case; every form a
/// template conjugates is listed, so "walks", "walk" and "walking" all change.
pub const REWORDINGS: [(&str, &str); 33] = [
    ("person", "human"),
    ("someone", "somebody"),
    ("robot", "machine"),
    ("then", "subsequently"),
    ("walk", "stride"),
    ("walks", "strides"),
    ("walking", "striding"),
    ("stroll", "amble"),
    ("strolls", "ambles"),
    ("strolling", "ambling"),
    ("jog", "lope"),
    ("jogs", "lopes"),
    ("jogging", "loping"),
    ("run", "race"),
    ("runs", "races"),
    ("running", "racing"),
    ("forward", "onward"),
    ("forwards", "onwards"),
    ("backward", "rearward"),
    ("backwards", "rearwards"),
    ("slowly", "lazily"),
    ("quickly", "hastily"),
    ("jump", "spring"),
    ("jumps", "springs"),
    ("jumping", "springing"),
    ("lean", "incline"),
    ("leans", "inclines"),
    ("leaning", "inclining"),
    ("raise", "elevate"),
    ("raises", "elevates"),
    ("raising", "elevating"),
    ("still", "motionless"),
    ("punches", "strikes"),
];

/// `caption` with every word of [`REWORDINGS`] swapped for its synonym (a capital first letter
/// kept), or `None` when it has none of them.
pub fn reword(caption: &str) -> Option<String> {
    let mut out = String::with_capacity(caption.len() + 16);
    let mut changed = false;
    let mut rest = caption;
    while !rest.is_empty() {
        let word_len = rest
            .find(|c: char| !c.is_alphanumeric())
            .unwrap_or(rest.len());
        if word_len == 0 {
            let ch = rest.chars().next().expect("not empty");
            out.push(ch);
            rest = &rest[ch.len_utf8()..];
            continue;
        }
        let word = &rest[..word_len];
        let lower = word.to_lowercase();
        match REWORDINGS.iter().find(|(from, _)| *from == lower) {
            Some((_, to)) => {
                changed = true;
                if word.starts_with(char::is_uppercase) {
                    out.push_str(&crate::caption::capitalise(to));
                } else {
                    out.push_str(to);
                }
            }
            None => out.push_str(word),
        }
        rest = &rest[word_len..];
    }
    changed.then_some(out)
}
