//! Names of the estimated parameters and the layout of the parameter vector.
//!
//! Layout of θ (row-major, unlike the seed paper's (9) which permutes the entries):
//! `[b_x b_y b_z  M_xx M_xy M_xz  M_yx M_yy M_yz  M_zx M_zy M_zz]`, followed, when the
//! temperature model is fitted, by the same twelve per-°C terms `[bt_* Mt_**]`.

use core::fmt;

/// Number of parameters of the constant model.
pub const N_CONST: usize = 12;
/// Number of parameters of the temperature model.
pub const N_TEMP: usize = 24;

const AXES: [char; 3] = ['x', 'y', 'z'];

/// Axis letter for index 0..3.
pub fn axis_name(k: usize) -> char {
    AXES.get(k).copied().unwrap_or('?')
}

/// One entry of θ.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Param {
    /// `b_i`.
    Bias(u8),
    /// `M_ij` (row `i` = sensor axis, column `j` = truth axis).
    M(u8, u8),
    /// `bt_i` (per °C).
    BiasPerC(u8),
    /// `Mt_ij` (per °C).
    MPerC(u8, u8),
}

impl Param {
    /// The parameter at position `i` of θ.
    pub fn from_index(i: usize) -> Option<Param> {
        let (base, temp) = match i {
            0..=11 => (i, false),
            12..=23 => (i - 12, true),
            _ => return None,
        };
        Some(match (base, temp) {
            (0..=2, false) => Param::Bias(base as u8),
            (0..=2, true) => Param::BiasPerC(base as u8),
            (_, false) => Param::M(((base - 3) / 3) as u8, ((base - 3) % 3) as u8),
            (_, true) => Param::MPerC(((base - 3) / 3) as u8, ((base - 3) % 3) as u8),
        })
    }

    /// Position in θ.
    pub fn index(self) -> usize {
        match self {
            Param::Bias(i) => i as usize,
            Param::M(i, j) => 3 + 3 * i as usize + j as usize,
            Param::BiasPerC(i) => 12 + i as usize,
            Param::MPerC(i, j) => 15 + 3 * i as usize + j as usize,
        }
    }

    /// Temperature coefficient?
    pub fn is_temperature_term(self) -> bool {
        matches!(self, Param::BiasPerC(_) | Param::MPerC(..))
    }
}

impl fmt::Display for Param {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Param::Bias(i) => write!(f, "b_{}", axis_name(i as usize)),
            Param::M(i, j) => write!(f, "M_{}{}", axis_name(i as usize), axis_name(j as usize)),
            Param::BiasPerC(i) => write!(f, "bt_{}", axis_name(i as usize)),
            Param::MPerC(i, j) => {
                write!(f, "Mt_{}{}", axis_name(i as usize), axis_name(j as usize))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use alloc::string::ToString;

    #[test]
    fn index_roundtrip_and_names() {
        for i in 0..N_TEMP {
            assert_eq!(Param::from_index(i).unwrap().index(), i);
        }
        assert!(Param::from_index(24).is_none());
        assert_eq!(Param::from_index(2).unwrap().to_string(), "b_z");
        assert_eq!(Param::from_index(11).unwrap().to_string(), "M_zz");
        assert_eq!(Param::from_index(4).unwrap().to_string(), "M_xy");
        assert_eq!(Param::from_index(16).unwrap().to_string(), "Mt_xy");
        assert!(Param::from_index(13).unwrap().is_temperature_term());
    }
}
