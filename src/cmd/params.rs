//! `sans params` and `sans scenarios`: the listings.

use super::{print_out, Failure};
use crate::cli::ParamsArgs;
use sans::params::{Listing, MarkdownListing, TomlListing};

/// `sans params`: every parameter, as a table, a config file or the Markdown page.
pub fn run(a: ParamsArgs) -> Result<(), Failure> {
    let ParamsArgs { toml, markdown } = a;
    if markdown {
        print_out(&MarkdownListing.to_string())
    } else if toml {
        print_out(&TomlListing.to_string())
    } else {
        print_out(&Listing.to_string())
    }
}

/// `sans scenarios`: one line each.
pub fn scenarios() -> Result<(), Failure> {
    let list: String = sans::sim::SCENARIOS
        .iter()
        .map(|s| format!("{:<14} {}\n", s.name, s.summary))
        .collect();
    print_out(&list)
}
