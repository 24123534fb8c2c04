//! `/dev/i2c-N` through `linux-embedded-hal` (feature `linux`).

pub use linux_embedded_hal::I2cdev;

use crate::boards::BoardError;

/// Opens a Linux I2C bus; the error names the device file.
pub fn open_bus(path: &str) -> Result<I2cdev, BoardError> {
    I2cdev::new(path).map_err(|e| BoardError::Config(format!("{path}: cannot open I2C bus: {e}")))
}
