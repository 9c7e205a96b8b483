//! index.html: every section of the report on one page that reads offline. Images and
//! downloads are relative links into the report directory, the style is inline, nothing is
//! fetched from a network.
//!
//! A short inline script runs when the page has loaded: it counts the images and names those
//! that did not load in `data-images` / `data-broken` on `<body>`, and puts a visible warning on
//! the page for each broken one. The browser test reads those attributes.

use std::fmt::Write as _;

use super::data::TextTable;
use super::{Item, Section};

/// Escape text for HTML.
pub fn escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

/// Text with `code` spans (backticks) as <code>.
fn inline(s: &str) -> String {
    let mut out = String::new();
    for (i, part) in s.split('`').enumerate() {
        if i % 2 == 1 {
            let _ = write!(out, "<code>{}</code>", escape(part));
        } else {
            out.push_str(&escape(part));
        }
    }
    out
}

/// A URL path segment for a file in the report directory.
fn href(name: &str) -> String {
    let mut out = String::new();
    for b in name.bytes() {
        match b {
            b'A'..=b'Z' | b'a'..=b'z' | b'0'..=b'9' | b'-' | b'_' | b'.' | b'/' => {
                out.push(b as char)
            }
            b => {
                let _ = write!(out, "%{b:02X}");
            }
        }
    }
    out
}

const STYLE: &str = "body{font-family:'DejaVu Sans',Verdana,sans-serif;max-width:1100px;\
margin:2em auto;padding:0 1em;color:#222;line-height:1.45}\
h1{font-size:1.7em}h2{margin-top:2.2em;border-bottom:1px solid #ccc;padding-bottom:.2em}\
nav li{margin:.15em 0}figure{margin:1.5em 0}figure img{max-width:100%;border:1px solid #ddd}\
figcaption{font-size:.92em;color:#444;margin-top:.3em}\
table{border-collapse:collapse;font-size:.86em;margin:.6em 0;display:block;overflow-x:auto}\
th,td{border:1px solid #ccc;padding:.25em .5em;text-align:right;white-space:nowrap}\
th{background:#f3f3f3}td:first-child,th:first-child{text-align:left}\
code{background:#f3f3f3;padding:0 .2em}.caption{font-size:.92em;color:#444}\
.broken{color:#b00;font-weight:bold}.meta{color:#666;font-size:.9em}";

const SCRIPT: &str = "window.addEventListener('load',function(){\
var im=Array.prototype.slice.call(document.images);\
var bad=im.filter(function(i){return !(i.complete&&i.naturalWidth>0);});\
document.body.setAttribute('data-images',String(im.length));\
document.body.setAttribute('data-broken',bad.map(function(i){return i.getAttribute('src');}).join(' '));\
bad.forEach(function(i){var p=document.createElement('p');p.className='broken';\
p.textContent='image missing: '+i.getAttribute('src');i.parentNode.insertBefore(p,i);});});";

fn table_html(t: &TextTable) -> String {
    let mut h = String::from("<table><thead><tr>");
    for c in &t.header {
        let _ = write!(h, "<th>{}</th>", escape(c));
    }
    h.push_str("</tr></thead><tbody>");
    for r in &t.rows {
        h.push_str("<tr>");
        for c in r {
            let _ = write!(h, "<td>{}</td>", escape(c));
        }
        h.push_str("</tr>");
    }
    h.push_str("</tbody></table>");
    h
}

/// The page: `title`, a line of `meta` (run and pipeline), the sections with a contents list,
/// then `notes` (what the run did not have).
pub fn render(title: &str, meta: &str, sections: &[Section], notes: &[String]) -> String {
    let mut h = String::new();
    let _ = write!(
        h,
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\
         <meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\
         <title>{}</title><style>{STYLE}</style></head>\n<body>\n<h1>{}</h1>\n\
         <p class=\"meta\">{}</p>\n<nav><ol>",
        escape(title),
        escape(title),
        inline(meta)
    );
    for (i, s) in sections.iter().enumerate() {
        let _ = write!(h, "<li><a href=\"#s{i}\">{}</a></li>", inline(&s.title));
    }
    h.push_str("</ol></nav>\n");
    for (i, s) in sections.iter().enumerate() {
        let _ = write!(
            h,
            "<section id=\"s{i}\">\n<h2>{}</h2>\n<p>{}</p>\n",
            inline(&s.title),
            inline(&s.intro)
        );
        for item in &s.items {
            match item {
                Item::Figure(f) => {
                    let img = format!(
                        "<img src=\"{}\" alt=\"{}\" loading=\"eager\">",
                        href(&f.png),
                        escape(&f.caption)
                    );
                    let img = match &f.svg {
                        Some(svg) => format!("<a href=\"{}\" title=\"SVG\">{img}</a>", href(svg)),
                        None => img,
                    };
                    let _ = writeln!(
                        h,
                        "<figure>{img}<figcaption>{}</figcaption></figure>",
                        inline(&f.caption)
                    );
                }
                Item::Table { caption, table } => {
                    let _ = write!(
                        h,
                        "<p class=\"caption\">{}</p>\n{}\n",
                        inline(caption),
                        table_html(table)
                    );
                }
                Item::Files { caption, files } => {
                    let links: Vec<String> = files
                        .iter()
                        .map(|f| format!("<a href=\"{}\">{}</a>", href(f), escape(f)))
                        .collect();
                    let _ = writeln!(
                        h,
                        "<p class=\"caption\">{}: {}</p>",
                        inline(caption),
                        links.join(", ")
                    );
                }
            }
        }
        h.push_str("</section>\n");
    }
    if !notes.is_empty() {
        h.push_str("<h2>Not in this run</h2>\n<ul>");
        for n in notes {
            let _ = write!(h, "<li>{}</li>", inline(n));
        }
        h.push_str("</ul>\n");
    }
    let _ = write!(h, "<script>{SCRIPT}</script>\n</body></html>\n");
    h
}

#[cfg(test)]
mod tests {
    use super::super::Figure;
    use super::*;

    #[test]
    fn the_page_links_its_files_relatively_and_escapes_text() {
        let sections = vec![Section {
            title: "Table 1 (`al`)".into(),
            intro: "a < b & c".into(),
            items: vec![
                Item::Figure(Figure {
                    png: "al A.png".into(),
                    svg: Some("al A.svg".into()),
                    caption: "curves".into(),
                }),
                Item::Table {
                    caption: "t".into(),
                    table: TextTable {
                        header: vec!["x".into()],
                        rows: vec![vec!["<1>".into()]],
                    },
                },
                Item::Files {
                    caption: "download".into(),
                    files: vec!["al_table1.csv".into()],
                },
            ],
        }];
        let h = render(
            "report",
            "run `runs/x`",
            &sections,
            &["no perception".into()],
        );
        assert!(h.contains("<img src=\"al%20A.png\""));
        assert!(h.contains("<a href=\"al%20A.svg\""));
        assert!(h.contains("<code>al</code>") && h.contains("a &lt; b &amp; c"));
        assert!(h.contains("<td>&lt;1&gt;</td>") && h.contains("href=\"al_table1.csv\""));
        assert!(h.contains("Not in this run") && h.contains("data-broken"));
        assert!(
            !h.contains("http://") && !h.contains("https://"),
            "nothing from a network"
        );
    }
}
