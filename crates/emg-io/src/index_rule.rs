//! Arithmetic on a file's `{index}`: how a dataset that numbers its trials `classe_0 ..
//! classe_27` says which gesture and repetition each one is (`index % 7`, `index / 7`), so that
//! nothing is renamed by hand. Integers, `+ - * / %` with the usual precedence, parentheses, and
//! the one variable `index`; division and remainder by zero, a negative or overflowing result
//! are refused naming the rule and the index.

/// A parsed rule.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IndexRule {
    text: String,
    expr: Expr,
}

#[derive(Debug, Clone, PartialEq, Eq)]
enum Expr {
    Index,
    Number(i64),
    Op(Box<Expr>, u8, Box<Expr>),
}

impl IndexRule {
    /// Parses `text`; the error says where it stops making sense.
    pub fn parse(text: &str) -> Result<Self, String> {
        let tokens = tokens(text)?;
        let mut p = Parser { tokens: &tokens, at: 0 };
        let expr = p.sum()?;
        if p.at != tokens.len() {
            return Err(format!("rule {text:?}: unexpected {} after a whole expression", tokens[p.at].show()));
        }
        if !expr.uses_index() {
            return Err(format!("rule {text:?} does not use `index`: every file would get the same value"));
        }
        Ok(IndexRule { text: text.trim().to_string(), expr })
    }

    /// The rule as written.
    pub fn as_str(&self) -> &str {
        &self.text
    }

    /// The rule's value for `index`.
    pub fn apply(&self, index: u64) -> Result<u64, String> {
        let i = i64::try_from(index).map_err(|_| format!("index {index} is too large"))?;
        let v = self.expr.eval(i).ok_or_else(|| format!("{} with index = {index} divides by zero or overflows", self.text))?;
        u64::try_from(v).map_err(|_| format!("{} with index = {index} is {v}, below 0", self.text))
    }
}

impl Expr {
    fn uses_index(&self) -> bool {
        match self {
            Expr::Index => true,
            Expr::Number(_) => false,
            Expr::Op(a, _, b) => a.uses_index() || b.uses_index(),
        }
    }

    fn eval(&self, index: i64) -> Option<i64> {
        match self {
            Expr::Index => Some(index),
            Expr::Number(n) => Some(*n),
            Expr::Op(a, op, b) => {
                let (a, b) = (a.eval(index)?, b.eval(index)?);
                match op {
                    b'+' => a.checked_add(b),
                    b'-' => a.checked_sub(b),
                    b'*' => a.checked_mul(b),
                    b'/' => a.checked_div_euclid(b),
                    _ => a.checked_rem_euclid(b),
                }
            }
        }
    }
}

#[derive(Debug, Clone, PartialEq, Eq)]
enum Token {
    Index,
    Number(i64),
    Op(u8),
    Open,
    Close,
}

impl Token {
    fn show(&self) -> String {
        match self {
            Token::Index => "`index`".into(),
            Token::Number(n) => format!("`{n}`"),
            Token::Op(c) => format!("`{}`", *c as char),
            Token::Open => "`(`".into(),
            Token::Close => "`)`".into(),
        }
    }
}

fn tokens(text: &str) -> Result<Vec<Token>, String> {
    let b = text.as_bytes();
    let (mut out, mut i) = (Vec::new(), 0);
    while i < b.len() {
        match b[i] {
            b' ' | b'\t' => i += 1,
            b'(' | b')' => {
                out.push(if b[i] == b'(' { Token::Open } else { Token::Close });
                i += 1;
            }
            c @ (b'+' | b'-' | b'*' | b'/' | b'%') => {
                out.push(Token::Op(c));
                i += 1;
            }
            b'0'..=b'9' => {
                let start = i;
                while i < b.len() && b[i].is_ascii_digit() {
                    i += 1;
                }
                let n = text[start..i].parse().map_err(|_| format!("rule {text:?}: {} is too large", &text[start..i]))?;
                out.push(Token::Number(n));
            }
            _ if text[i..].starts_with("index") => {
                out.push(Token::Index);
                i += 5;
            }
            _ => {
                let rest: String = text[i..].chars().take(8).collect();
                return Err(format!("rule {text:?}: {rest:?} is not `index`, a whole number, an operator (+ - * / %) or a parenthesis"));
            }
        }
    }
    if out.is_empty() {
        return Err("an empty rule (e.g. \"index % 7\")".into());
    }
    Ok(out)
}

struct Parser<'t> {
    tokens: &'t [Token],
    at: usize,
}

impl Parser<'_> {
    fn sum(&mut self) -> Result<Expr, String> {
        let mut e = self.product()?;
        while let Some(Token::Op(op @ (b'+' | b'-'))) = self.tokens.get(self.at) {
            self.at += 1;
            e = Expr::Op(Box::new(e), *op, Box::new(self.product()?));
        }
        Ok(e)
    }

    fn product(&mut self) -> Result<Expr, String> {
        let mut e = self.atom()?;
        while let Some(Token::Op(op @ (b'*' | b'/' | b'%'))) = self.tokens.get(self.at) {
            self.at += 1;
            e = Expr::Op(Box::new(e), *op, Box::new(self.atom()?));
        }
        Ok(e)
    }

    fn atom(&mut self) -> Result<Expr, String> {
        let t = self.tokens.get(self.at).cloned();
        self.at += 1;
        match t {
            Some(Token::Index) => Ok(Expr::Index),
            Some(Token::Number(n)) => Ok(Expr::Number(n)),
            Some(Token::Open) => {
                let e = self.sum()?;
                match self.tokens.get(self.at) {
                    Some(Token::Close) => {
                        self.at += 1;
                        Ok(e)
                    }
                    _ => Err("a `(` without its `)`".into()),
                }
            }
            Some(t) => Err(format!("{} where `index`, a number or `(` belongs", t.show())),
            None => Err("the rule ends where `index`, a number or `(` belongs".into()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rules_compute_class_and_repetition_from_an_index() {
        let class = IndexRule::parse("index % 7").unwrap();
        let rep = IndexRule::parse("index / 7").unwrap();
        let got: Vec<(u64, u64)> = [0, 6, 7, 13, 27].iter().map(|i| (class.apply(*i).unwrap(), rep.apply(*i).unwrap())).collect();
        assert_eq!(got, [(0, 0), (6, 0), (0, 1), (6, 1), (6, 3)]);
        assert_eq!(IndexRule::parse("(index - 1) % 7").unwrap().apply(8), Ok(0));
        assert_eq!(IndexRule::parse("index - 1 % 7").unwrap().apply(8), Ok(7), "precedence: % before -");
        assert_eq!(IndexRule::parse(" 2*index+1 ").unwrap().apply(3), Ok(7));
    }

    #[test]
    fn bad_rules_and_bad_values_are_named() {
        assert!(IndexRule::parse("").unwrap_err().contains("empty rule"));
        assert!(IndexRule::parse("7").unwrap_err().contains("does not use `index`"));
        assert!(IndexRule::parse("idx % 7").unwrap_err().contains("\"idx % 7\" is not `index`"));
        assert!(IndexRule::parse("index %").unwrap_err().contains("ends where"));
        assert!(IndexRule::parse("(index % 7").unwrap_err().contains("without its `)`"));
        assert!(IndexRule::parse("index 7").unwrap_err().contains("unexpected `7`"));
        assert!(IndexRule::parse("index % 0").unwrap().apply(3).unwrap_err().contains("divides by zero"));
        assert!(IndexRule::parse("index - 1").unwrap().apply(0).unwrap_err().contains("is -1, below 0"));
        assert!(IndexRule::parse("index * 9223372036854775807").unwrap().apply(2).unwrap_err().contains("overflows"));
    }
}
