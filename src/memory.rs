//! Memory checks before large allocations: an image size that input controls (a render's
//! resolution, an EXR header) is weighed against the memory the machine has, so an absurd one
//! is a clear error instead of an allocation abort.

/// Bytes of memory this process could still get: `MemAvailable` plus free swap from
/// `/proc/meminfo`; `None` where that is unknown (then nothing is refused here).
pub fn available_bytes() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let field = |name: &str| -> Option<u64> {
        let line = text.lines().find(|l| l.starts_with(name))?;
        let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
        Some(kb * 1024)
    };
    Some(field("MemAvailable:")? + field("SwapFree:").unwrap_or(0))
}

/// Gigabytes, for messages.
fn gb(bytes: u64) -> f64 {
    bytes as f64 / 1e9
}

/// An allocation the machine cannot hold.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MemoryError {
    /// `what` needs `needed` bytes; `available` are left.
    #[error("{what} needs {:.1} GB of memory, but only {:.1} GB are available", gb(*.needed), gb(*.available))]
    DoesNotFit {
        what: String,
        needed: u64,
        available: u64,
    },
    /// The film of a `width`×`height` render (and a pass's rows) does not fit.
    #[error("a {width}×{height} render (its film and a pass's rows) needs {:.1} GB of memory, but only {:.1} GB are available: render at a lower resolution", gb(*.needed), gb(*.available))]
    Film {
        width: u32,
        height: u32,
        needed: u64,
        available: u64,
    },
}

/// Refuses to allocate `bytes` for `what` when the machine does not have them.
pub fn check_fits(bytes: u64, what: &str) -> Result<(), MemoryError> {
    check_fits_in(bytes, available_bytes(), what)
}

/// [`check_fits`] against a known amount of `available` memory.
pub fn check_fits_in(bytes: u64, available: Option<u64>, what: &str) -> Result<(), MemoryError> {
    match available {
        Some(a) if bytes > a => Err(MemoryError::DoesNotFit {
            what: what.to_string(),
            needed: bytes,
            available: a,
        }),
        _ => Ok(()),
    }
}

/// Bytes a render of `width`×`height` holds at once: the film and the back buffer its passes
/// render into.
pub fn film_bytes(width: u32, height: u32) -> u64 {
    2 * width as u64 * height as u64 * std::mem::size_of::<crate::film::Pixel>() as u64
}

/// Checks that the film of a `width`×`height` render fits in memory, before it is allocated.
pub fn check_film(width: u32, height: u32) -> Result<(), MemoryError> {
    check_film_in(width, height, available_bytes())
}

/// [`check_film`] against a known amount of `available` memory.
pub fn check_film_in(width: u32, height: u32, available: Option<u64>) -> Result<(), MemoryError> {
    let needed = film_bytes(width, height);
    match available {
        Some(available) if needed > available => Err(MemoryError::Film {
            width,
            height,
            needed,
            available,
        }),
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The figures in the message are the request and what is available; a request that fits,
    /// or an unknown amount of memory, passes.
    #[test]
    fn refuses_what_does_not_fit() {
        let e = check_fits_in(137_000_000_000, Some(8_000_000_000), "a film").unwrap_err();
        assert_eq!(
            e,
            MemoryError::DoesNotFit {
                what: "a film".into(),
                needed: 137_000_000_000,
                available: 8_000_000_000
            }
        );
        assert_eq!(
            e.to_string(),
            "a film needs 137.0 GB of memory, but only 8.0 GB are available"
        );
        let e = check_film_in(32768, 32768, Some(8_000_000_000)).unwrap_err();
        assert!(
            matches!(e, MemoryError::Film { width: 32768, height: 32768, needed, .. } if needed == film_bytes(32768, 32768)),
            "{e:?}"
        );
        assert!(
            e.to_string()
                .starts_with("a 32768×32768 render (its film and a pass's rows) needs ")
                && e.to_string()
                    .ends_with(" GB are available: render at a lower resolution"),
            "{e}"
        );
        assert!(check_film_in(64, 64, Some(8_000_000_000)).is_ok());
        assert!(check_fits_in(1 << 20, Some(8_000_000_000), "a film").is_ok());
        assert!(check_fits_in(u64::MAX, None, "a film").is_ok());
        assert!(film_bytes(32768, 32768) > 100_000_000_000);
    }
}
