// SPDX-License-Identifier: MIT
// Filling the self-contained HTML pages (viewer, training report) from their templates.
#pragma once

#include <string>

namespace p3d {

/// Text placed inside a <script> or <style> element must not close it: "</" becomes "<\/".
inline std::string script_safe(std::string s) {
  size_t pos = 0;
  while ((pos = s.find("</", pos)) != std::string::npos) {
    s.replace(pos, 2, "<\\/");
    pos += 3;
  }
  return s;
}

/// Text as HTML character data (&, <, > and quotes escaped).
inline std::string html_escape(const std::string& s) {
  std::string o;
  for (char c : s) {
    switch (c) {
      case '&': o += "&amp;"; break;
      case '<': o += "&lt;"; break;
      case '>': o += "&gt;"; break;
      case '"': o += "&quot;"; break;
      default: o += c;
    }
  }
  return o;
}

/// Replaces the first `key` of a template (placeholders appear once; later text may hold any).
inline void replace_once(std::string& s, const std::string& key, const std::string& value) {
  const size_t pos = s.find(key);
  if (pos != std::string::npos) s.replace(pos, key.size(), value);
}

}  // namespace p3d
