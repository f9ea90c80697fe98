//! Range checks shared by the config sections' `validate` functions: each refuses a value
//! with its key and a reason naming the value and the allowed range. A leaf module, so
//! every section (and `config`, which gathers them) can use it without a cycle.

/// A refused key path and the reason.
pub type Issue = (String, String);

/// `v` is finite and within [lo, hi].
pub fn within(key: &str, v: f64, lo: f64, hi: f64) -> Result<(), Issue> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(())
    } else {
        Err((key.to_string(), format!("{v} is outside [{lo}, {hi}]")))
    }
}

/// `v` is finite and within (0, hi].
pub fn positive_up_to(key: &str, v: f64, hi: f64) -> Result<(), Issue> {
    if v.is_finite() && v > 0.0 && v <= hi {
        Ok(())
    } else {
        Err((key.to_string(), format!("{v} is outside (0, {hi}]")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_name_the_key_the_value_and_the_bounds() {
        assert_eq!(within("a", 1.0, 0.0, 1.0), Ok(()));
        assert_eq!(
            within("a", f64::NAN, 0.0, 1.0),
            Err(("a".into(), "NaN is outside [0, 1]".into()))
        );
        assert_eq!(positive_up_to("b", 0.5, 1.0), Ok(()));
        assert_eq!(
            positive_up_to("b", 0.0, 2.0),
            Err(("b".into(), "0 is outside (0, 2]".into()))
        );
        assert!(positive_up_to("b", f64::INFINITY, f64::INFINITY).is_err());
    }
}
