//! "Natural" file-name order: digit runs compare as numbers, so `frame2.png` sorts before
//! `frame10.png`, as a person numbering frames expects.

use std::cmp::Ordering;

pub fn compare(a: &str, b: &str) -> Ordering {
    let (mut a_rest, mut b_rest) = (a, b);
    loop {
        match (a_rest.is_empty(), b_rest.is_empty()) {
            (true, true) => return a.cmp(b),
            (true, false) => return Ordering::Less,
            (false, true) => return Ordering::Greater,
            _ => {}
        }
        let (a_tok, a_tail) = split_token(a_rest);
        let (b_tok, b_tail) = split_token(b_rest);
        let a_digits = a_tok.as_bytes()[0].is_ascii_digit();
        let b_digits = b_tok.as_bytes()[0].is_ascii_digit();
        let ord = if a_digits && b_digits {
            let a_num = a_tok.trim_start_matches('0');
            let b_num = b_tok.trim_start_matches('0');
            a_num.len().cmp(&b_num.len()).then_with(|| a_num.cmp(b_num))
        } else {
            a_tok.cmp(b_tok)
        };
        if ord != Ordering::Equal {
            return ord;
        }
        (a_rest, b_rest) = (a_tail, b_tail);
    }
}

/// The leading run of digits or of non-digits, and the rest.
fn split_token(s: &str) -> (&str, &str) {
    let digits = s.as_bytes()[0].is_ascii_digit();
    let end = s
        .bytes()
        .position(|c| c.is_ascii_digit() != digits)
        .unwrap_or(s.len());
    s.split_at(end)
}

#[cfg(test)]
mod tests {
    use super::compare;

    #[test]
    fn numbers_sort_by_value_and_ties_fall_back_to_text() {
        let mut names = vec![
            "f10.png", "f2.png", "f1.png", "f02.png", "a/f3.png", "f100.png", "g.png",
        ];
        names.sort_by(|a, b| compare(a, b));
        assert_eq!(
            names,
            [
                "a/f3.png", "f1.png", "f02.png", "f2.png", "f10.png", "f100.png", "g.png"
            ]
        );
    }
}
