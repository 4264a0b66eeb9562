//! Force/torque sensors for the cell.
//!
//! - [`source`]: the [`FtSource`] interface every sensor implements, with staleness.
//! - [`ft300`]: the Robotiq FT 300's Modbus RTU and stream codec; [`ft300_driver`] its driver
//!   on a serial port; [`ft300_emu`] an emulator on a pseudo-terminal.
//! - [`netft`]: the ATI Net F/T's RDT codec and calibration; [`netft_driver`] its driver over
//!   UDP (calibration over HTTP or from a file); [`netft_emu`] an emulator on loopback.
//! - CRC-16/MODBUS: `crc` (internal to the FT 300 codec and its emulator).

pub(crate) mod crc;
pub mod error;
pub mod ft300;
pub mod ft300_driver;
pub mod ft300_emu;
pub mod netft;
pub mod netft_driver;
pub mod netft_emu;
pub mod source;

pub use error::FtError;
pub use ft300_driver::{Ft300, Ft300Config};
pub use ft300_emu::{Ft300Emulator, Ft300Faults};
pub use netft_driver::{CalibrationSource, NetFt, NetFtConfig};
pub use netft_emu::{NetFtEmulator, NetFtEmulatorConfig, NetFtFaults};
pub use source::{FtSample, FtSource, SourceStats};
